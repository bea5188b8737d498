# The paper's values for every node: the one place defaults come from.
# Equation numbers are those of the paper (shared/paper). Units: rad, rad/s, V, s.
# Values the paper leaves open (coulomb.delta_v, lugre.stribeck_velocity, the theta
# filter cut-off) are our choices; the README says why.
/**:
  ros__parameters:
    period: 0.001                 # h = 1 ms (5.1)
    reliable_recording: false     # loop publishers and recorder RELIABLE (README, Recording)
    realtime:                     # every node's process; all off here: `furuta run --realtime`
      sched_priority: 0           # SCHED_FIFO 1..99; 0 = normal scheduler
      cpu_affinity: ''            # e.g. '1' or '0,2-3'; '' = all CPUs
      timer_slack_ns: 0           # ns; 0 = kernel default (50 us)
      lock_memory: false          # mlockall (MCL_ONFAULT)
    model:                        # linear model (2), identified in 5.1
      a23: -11.0
      a43: 33.0
      b21: 45.0
      b41: -29.0                  # the paper's "b22"
    design:                       # closed-loop polynomial (5), 5.1
      omega1: 7.0
      zeta1: 0.7
      omega2: 5.0
      zeta2: 0.7

simulator:
  ros__parameters:
    mode: lockstep
    autostart: true
    duration: 0.0                 # s of sample time; 0 = until stopped
    disturbance_pulse: 0.05
    substeps: 10
    seed: 0
    initial_state: [0.0, 0.0, 0.02, 0.0]   # released 0.02 rad off upright
    lockstep_timeout: 2.0         # s of wall time; long, so a stalled process is not a miss
    command_timeout: 0.005
    plant:                        # the true plant; equal to the design model here
      a23: -11.0
      a43: 33.0
      b21: 45.0
      b41: -29.0
    friction:
      law: stiction               # Coulomb (6) with true stick-slip below fs
      fc_pos: 0.21
      fc_neg: 0.21
      fs_pos: 0.25
      fs_neg: 0.25
      viscous_pos: 0.0
      viscous_neg: 0.0
      stribeck_velocity: 0.01
      sigma0: 80.0
      sigma1: 1.5
      drift_amplitude: 0.0
      drift_period: 60.0
    sensors:
      theta_noise: 0.0002          # rad, below one 12-bit pot step (3.8e-4 rad)
      tach_noise: 0.02             # rad/s: an analog tachometer on a brushed motor
      tach_gain: 1.0               # V per rad/s, read by a 12-bit ADC over +-10 V
      tach_offset: 0.0

theta_filter:
  ros__parameters:
    cutoff: 100.0                 # rad/s: 14x the fastest closed-loop pole (7 rad/s)
    damping: 0.7
    limits:                       # readings beyond these are refused and counted; furuta run
      theta_reading: 0.8854       # derives them from the rig's calibration (docs/safety.md):
      phi_dot_reading: 10.0       # pot +-pi/4 (+0.1 rad for ~/zero), tach +-10 V / 1 V s/rad,
      phi_reading: 9.79           # phi: limits.phi_max 3.5 + one turn

controller:
  ros__parameters:
    gain: []                      # empty: L designed from design.*
    auto_arm: true
    arm_theta: 0.05
    arm_theta_dot: 0.5
    arm_hold: 0.05
    theta_limit: 0.7              # pot range is +-pi/4 = +-0.785 rad
    phi_limit: 3.0
    stale_after: 0.005            # five samples
    excitation:                   # PRBS on u_bar for furuta identify; 0 V = off
      amplitude: 0.0
      bit_period: 0.1               # 0.5 V with 0.1 s bits identifies a23 to ~1 %
      seed: 1

friction_compensator:
  ros__parameters:
    method: none
    coulomb:                      # (7) and (9)
      fc: 0.21
      fc_dir: []                  # [towards +phi, towards -phi]; empty: fc both ways (5.6)
      delta_v: 0.05               # rad/s: furuta sweep threshold (README, docs/observer.md)
    stiction:                     # (9)
      fs: 0.25
      fs_dir: []                  # [towards +phi, towards -phi]; empty: fs both ways
      velocity_threshold: 0.05    # rad/s: as delta_v, from the same sweep
    lugre:                        # (11), (12), 5.5
      alpha0: 0.21
      alpha1: 0.022
      alpha0_dir: []              # [v > 0, v < 0]; empty: alpha0 both ways
      alpha1_dir: []              # [v > 0, v < 0]; empty: alpha1 both ways
      sigma0: 80.0
      sigma1: 1.5
      stribeck_velocity: 0.1
      epsilon: 0.0
      k: 1.0
      K: []                       # empty: designed so that G(s) of (14) is SPR
      spr_design: robust          # K maximising the worst SPR margin over the box below
      spr_uncertainty: 0.2        # +-20 % on a23, a43, b21, b41 of (2)
      spr_zero: 5.0               # spr_design: cancel only
      spr_gain: 7.0               # K B (k = 1): from furuta sweep gain (docs/observer.md)

recorder:
  ros__parameters:
    bag_path: bags/run
    storage: mcap
    overwrite: false
    run_info: ''                  # furuta run fills it with the run's JSON description

driver:                           # furuta_hw driver node (the real rig); README 'Hardware'
  ros__parameters:
    port: /dev/ttyACM0
    baud: 921600                  # bit/s; PROTOCOL.md "Baud rate" has the budget
    board_watchdog_ms: 50         # board: no valid command for 50 ms -> output 0, latched
    command_timeout: 0.005        # s; PC side: no fresh command for five samples -> 0
    connect_timeout: 0.0          # s; 0 = exit at once when the port is missing or busy
    reconnect: true
    retry_interval: 0.5           # s
    sample_timeout: 0.1           # s
    calibration:
      counts_per_rev: 1000        # 250 pulses/rev x4 quadrature
      encoder_direction: 1
      encoder_zero: 0             # counts; ~/zero sets it
      tach_gain: 1.0              # V per rad/s
      tach_offset: 0.0            # V
      pot_offset: 0.0             # rad; ~/zero sets it
      pot_gain: 1.0
      dac_scale: 1.0              # DAC V per V of command
    limits:
      u_max: 10.0                 # V
      phi_max: 3.5                # rad; above the controller's phi_limit (3.0)
      theta_max: 0.78             # rad; just inside the pot range (+-pi/4)
viewer:                           # live Foxglove view (furuta run --foxglove); README 'Watch it live'
  ros__parameters:
    host: 127.0.0.1               # this host only; 0.0.0.0 serves every interface
    port: 8765                    # Foxglove's default; 0 = any free port
    rate: 100.0                   # Hz per loop topic (every 10th sample at 1 kHz)
    urdf_path: ''                 # '' = furuta_bringup/urdf/furuta.urdf
