"""The ROS layer every node of the stack shares (rclpy; the maths stays in furuta_core).

One module per concern: :mod:`~furuta_ros.parameters` (specs to declared parameters,
on-set validation, post-set apply), :mod:`~furuta_ros.qos`, :mod:`~furuta_ros.stamps`,
:mod:`~furuta_ros.cdr` (the one JointState CDR decoder, no rclpy) and
:mod:`~furuta_ros.joint_state` (raw subscriptions, the CDR writer),
:mod:`~furuta_ros.clock` (following the simulator's time mode), :mod:`~furuta_ros.diagnostics`
(signed statuses), :mod:`~furuta_ros.guard`, :mod:`~furuta_ros.realtime`,
:mod:`~furuta_ros.launcher_tie` (dying with the launcher), :mod:`~furuta_ros.main` (the
executor loop and main()) and :mod:`~furuta_ros.entry` (quiet console scripts, stdlib only).
Importing the package itself imports nothing.
"""
