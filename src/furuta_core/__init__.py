"""furuta_core: the ROS-free maths of the Furuta friction-compensation stack.

Units: angles in rad, angular rates in rad/s, the input u and every friction
value in the paper's normalised volts (V, range +-10 V), time in s.
The state vector is x = (phi, phi_dot, theta, theta_dot), theta = 0 upright.
This package never imports rclpy.
"""

from __future__ import annotations

__version__ = '0.1.0'
