# Paper-rig plant preset for the simulator: a plant that behaves like the paper's rig
# (sections 5.1, 5.2, 5.6) while the compensators keep the paper's parameters.
# Use: furuta run --params furuta_bringup/config/paper_rig.yaml   (furuta paper does)
#
# Calibration (see README, "The paper-rig preset"): the friction is LuGre (10) with
# Stribeck, about 20 % above the identified Fc = 0.21 towards +phi and 10 % below it
# towards -phi (a brushed motor is asymmetric, 5.6), with a little viscous friction,
# and all levels drift by +-15 % with a 10 s period (time variation, 5.4 and 5.6). Sensors: the
# 12-bit potentiometer (3.8e-4 rad) with 2e-4 rad noise and a tachometer with
# 0.02 rad/s noise (an analog tachometer on a brushed motor is noisy, 5.1).
simulator:
  ros__parameters:
    initial_state: [0.0, 0.0, 0.02, 0.0]   # released 0.02 rad off upright
    friction:
      law: lugre
      fc_pos: 0.25
      fc_neg: 0.19
      fs_pos: 0.31
      fs_neg: 0.25
      viscous_pos: 0.05
      viscous_neg: 0.05
      stribeck_velocity: 0.05
      sigma0: 80.0
      sigma1: 1.5
      drift_amplitude: 0.15
      drift_period: 10.0          # s: a 30 s run spans 2.8 periods (README, the preset)
    sensors:
      theta_noise: 0.0002
      tach_noise: 0.02
