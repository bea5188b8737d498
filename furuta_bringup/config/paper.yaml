# Every node's defaults as a parameter file, generated from the parameter specs
# (src/furuta_core/params.py) by `furuta params --yaml`; do not edit: the specs are
# the one place defaults come from, and this file only restates them.
# Equation numbers are the paper's (shared/paper). Units: rad, rad/s, V, s.
/**:
  ros__parameters:
    command_timeout: 0.005  # PC-side watchdog: no fresh command for this long -> the driver sends 0 (counted) [s]
    design.omega1: 7.0  # omega1 of the closed-loop polynomial (5) [rad/s]
    design.omega2: 5.0  # omega2 of the closed-loop polynomial (5) [rad/s]
    design.zeta1: 0.7  # zeta1 of the closed-loop polynomial (5)
    design.zeta2: 0.7  # zeta2 of the closed-loop polynomial (5)
    model.a23: -11.0  # a23 of the linear model (2) used for design [1/s^2]
    model.a43: 33.0  # a43 of the linear model (2) used for design [1/s^2]
    model.b21: 45.0  # b21 of the linear model (2) used for design [rad/(V s^2)]
    model.b41: -29.0  # b41 of the linear model (2) used for design (the paper calls it b22) [rad/(V s^2)]
    period: 0.001  # sampling period h [s]
    realtime.cpu_affinity: ''  # CPUs the process may run on, e.g. '1' or '0,2-3' ('': off, all CPUs)
    realtime.lock_memory: false  # mlockall(MCL_CURRENT|MCL_FUTURE|MCL_ONFAULT): its pages are never swapped out (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK)
    realtime.sched_priority: 0  # SCHED_FIFO priority of the process (0: off, the normal scheduler; needs CAP_SYS_NICE or an rtprio limit)
    realtime.timer_slack_ns: 0  # timer slack of its threads (0: off, the kernel default of 50 us; 1: the tightest wake-ups) [ns]
    record_tap: ''  # Unix socket of a recorder's tap (its tap_path) to hand every loop message this node publishes to, besides DDS ('': off); never blocks the loop: what the recorder does not take in time is dropped and counted
    reliable_recording: false  # offer the loop topics this node publishes RELIABLE (keep last 2000: 2 s at 1 kHz) so a reliable recorder gets every sample; its own subscriptions stay best effort

simulator:
  ros__parameters:
    mode: lockstep  # time mode: lockstep publishes /clock and waits for each command
    substeps: 10  # plant integration sub-steps per sample
    seed: 0  # seed of the sensor-noise generator
    initial_state: [0.0, 0.0, 0.02, 0.0]  # initial (phi, phi_dot, theta, theta_dot) [rad, rad/s]
    autostart: true  # start sampling by itself once its topics have matched (false: wait for the ~/start service)
    duration: 0.0  # stop sampling after this much sample time (0: run until stopped) [s]
    disturbance_pulse: 0.05  # length of an arm torque pulse sent on the disturbance topic [s]
    lockstep_timeout: 2.0  # lockstep: wall time to wait for a command before a miss [s]
    plant.a23: -11.0  # true plant a23 [1/s^2]
    plant.a43: 33.0  # true plant a43 [1/s^2]
    plant.b21: 45.0  # true plant b21 [rad/(V s^2)]
    plant.b41: -29.0  # true plant b41 [rad/(V s^2)]
    friction.law: stiction  # plant friction law on the arm joint
    friction.fc_pos: 0.21  # Coulomb level (LuGre alpha0) for phi_dot > 0 [V]
    friction.fc_neg: 0.21  # Coulomb level (LuGre alpha0) for phi_dot < 0 [V]
    friction.fs_pos: 0.25  # static level (LuGre alpha0 + alpha1) towards phi > 0 [V]
    friction.fs_neg: 0.25  # static level (LuGre alpha0 + alpha1) towards phi < 0 [V]
    friction.viscous_pos: 0.0  # viscous coefficient for phi_dot > 0 [V s/rad]
    friction.viscous_neg: 0.0  # viscous coefficient for phi_dot < 0 [V s/rad]
    friction.stribeck_velocity: 0.01  # Stribeck velocity vs of the plant LuGre law [rad/s]
    friction.sigma0: 80.0  # LuGre bristle stiffness sigma0 of the plant [V/rad]
    friction.sigma1: 1.5  # LuGre bristle damping sigma1 of the plant [V s/rad]
    friction.drift_amplitude: 0.0  # relative slow drift of all friction levels
    friction.drift_period: 60.0  # period of the friction drift [s]
    sensors.theta_noise: 0.0002  # potentiometer noise std before quantisation [rad]
    sensors.tach_noise: 0.02  # tachometer noise std [rad/s]
    sensors.tach_gain: 1.0  # tachometer gain [V/(rad/s)]
    sensors.tach_offset: 0.0  # tachometer offset [V]

theta_filter:
  ros__parameters:
    cutoff: 100.0  # natural frequency of the second-order theta low-pass [rad/s]
    damping: 0.7  # damping ratio of the theta low-pass
    limits.theta_reading: 0.8854  # refuse (count) a joint state with theta beyond +-this: the potentiometer's range under the rig's calibration (furuta run derives it) [rad]
    limits.phi_dot_reading: 10.0  # refuse (count) a joint state with phi_dot beyond +-this: the tachometer's +-10 V under the rig's calibration (furuta run derives it) [rad/s]
    limits.phi_reading: 9.79  # refuse (count) a joint state with phi beyond +-this: phi_limit plus a margin of one turn (furuta run derives it) [rad]

controller:
  ros__parameters:
    gain: []  # explicit L (empty: designed from design.*)
    auto_arm: true  # start armed (waiting) instead of disarmed
    arm_theta: 0.05  # balance once |theta| stays below this [rad]
    arm_theta_dot: 0.5  # balance once |theta_dot| stays below this [rad/s]
    arm_hold: 0.05  # how long theta must stay small and still before balancing [s]
    theta_limit: 0.7  # fault when |theta| exceeds this (margin inside the +-pi/4 pot range) [rad]
    phi_limit: 3.0  # fault when |phi| exceeds this [rad]
    stale_after: 0.02  # fault (while balancing) when the newest state is older than this; the driver and simulator refuse commands older than command_timeout [s]
    excitation.amplitude: 0.0  # PRBS added to u_bar while balancing, for identification (0: off) [V]
    excitation.bit_period: 0.1  # duration of one PRBS bit [s]
    excitation.seed: 1  # PRBS generator seed

friction_compensator:
  ros__parameters:
    method: none  # friction compensation method
    coulomb.fc: 0.21  # Coulomb level Fc of (7) and (9) [V]
    coulomb.delta_v: 0.05  # linear zone delta_v of (7) [rad/s]
    stiction.fs: 0.25  # stiction level Fs of (9) [V]
    stiction.velocity_threshold: 0.05  # |phi_dot| below this counts as phi_dot = 0 in (9) [rad/s]
    lugre.alpha0: 0.21  # alpha0 of g(v) [V]
    lugre.alpha1: 0.022  # alpha1 of g(v) [V]
    coulomb.fc_dir: []  # asymmetric Fc of (7) and (9): [towards +phi, towards -phi] (empty: coulomb.fc both ways) [V]
    stiction.fs_dir: []  # asymmetric Fs of (9): [towards +phi, towards -phi] (empty: stiction.fs both ways) [V]
    lugre.alpha0_dir: []  # asymmetric alpha0 of g(v): [v > 0, v < 0] (empty: lugre.alpha0 both ways) [V]
    lugre.alpha1_dir: []  # asymmetric alpha1 of g(v): [v > 0, v < 0] (empty: lugre.alpha1 both ways) [V]
    lugre.sigma0: 80.0  # bristle stiffness sigma0 [V/rad]
    lugre.sigma1: 1.5  # bristle damping sigma1 [V s/rad]
    lugre.stribeck_velocity: 0.1  # Stribeck velocity vs of g(v) [rad/s]
    lugre.epsilon: 0.0  # regularisation epsilon of (11) [1/s]
    lugre.k: 1.0  # observer feedback gain k of (12)
    lugre.K: []  # explicit K of e = K x (empty: designed SPR)
    lugre.spr_zero: 5.0  # designed K: the free zero of G(s) [rad/s]
    lugre.spr_gain: 7.0  # designed K: K B, the high-frequency gain of G / sigma1
    lugre.spr_design: robust  # designed K: 'robust' maximises the worst SPR margin over the lugre.spr_uncertainty box; 'cancel' cancels the fast pole pair (lugre.spr_zero)
    lugre.spr_uncertainty: 0.2  # designed K (robust): relative half-width of the box on a23, a43, b21, b41 of (2) in which G(s) must stay SPR

recorder:
  ros__parameters:
    bag_path: bags/run  # directory of the rosbag2 bag to write
    storage: mcap  # bag storage plugin
    overwrite: false  # replace an existing bag at bag_path
    run_info: ''  # JSON description of the run, stored in the bag
    reader_thread: false  # read the topics on a thread of the recorder's own, not on its executor's: beside the loop in one process, the loop's callbacks never wait for a batch, and its realtime.* settings apply to that thread only (furuta run: composed, realtime)
    tap_path: ''  # Unix socket to take the loop topics from the loop nodes' taps (their record_tap) instead of subscribing to them ('': subscribe); the bag then holds what those nodes published, with the publish time

driver:
  ros__parameters:
    port: /dev/ttyACM0  # serial device of the board (a symlink works, e.g. the emulator link)
    baud: 921600  # UART rate, 8N1 (ignored by USB CDC-ACM boards) [bit/s]
    board_watchdog_ms: 50  # board watchdog requested in HELLO: no valid command for this long -> the board outputs 0 and latches WATCHDOG_TRIPPED [ms]
    connect_timeout: 0.0  # at start, retry a missing, busy or silent port for this long (0: exit at once) [s]
    reconnect: true  # after an unplug, reconnect when the port returns (false: exit non-zero)
    retry_interval: 0.5  # time between attempts to reopen the port [s]
    sample_timeout: 0.1  # no sample for this long while streaming -> stalled; twice this -> new HELLO [s]
    calibration.counts_per_rev: 1000  # arm encoder counts per revolution (250 pulses x4 quadrature); must match the board [counts]
    calibration.encoder_direction: 1  # sign of phi per encoder count: 1 or -1
    calibration.encoder_zero: 0  # encoder count that reads phi = 0 (~/zero sets it) [counts]
    calibration.tach_gain: 1.0  # tachometer gain (negative: leads reversed); |gain| >= 1e-3 [V/(rad/s)]
    calibration.tach_offset: 0.0  # tachometer voltage at rest [V]
    calibration.pot_offset: 0.0  # potentiometer angle that reads theta = 0 (~/zero sets it) [rad]
    calibration.pot_gain: 1.0  # potentiometer gain, theta = gain (angle - offset); |gain| >= 1e-3
    calibration.dac_scale: 1.0  # DAC volts per volt of command u (negative reverses the motor); |scale| >= 1e-3 [V/V]
    limits.u_max: 10.0  # commands are clamped to +-u_max [V]
    limits.phi_max: 3.5  # driver cut-off: output 0 while |phi| exceeds this [rad]
    limits.theta_max: 0.78  # driver cut-off: output 0 while |theta| exceeds this [rad]

viewer:
  ros__parameters:
    host: '127.0.0.1'  # address the Foxglove WebSocket server binds to ('0.0.0.0': every interface; the default keeps the view on this host)
    port: 8765  # TCP port of the Foxglove WebSocket server (0: any free port, reported in the log and the diagnostics)
    rate: 100.0  # rate at which each loop topic and the transforms are forwarded, on the samples' stamps (the loop runs at 1/period) [Hz]
    urdf_path: ''  # URDF served as robot_description ('': the rig's, furuta_bringup/urdf/furuta.urdf)
