# Per-direction friction levels [towards +phi, towards -phi] identified by `furuta identify` from runs/ident_rig
# Fc+ 0.2472 V [0.2309, 0.2635], Fc- 0.1978 V [0.1797, 0.2159] (95 %, delta method on the joint Newey-West covariance of both regressions)
# Fc+ - Fc- = 0.04944 V [0.03398, 0.06491]: significant
# Fs+: breakaway level 0.1913 V [0.1113, 0.218] (percentile bootstrap over the stuck stretches (2000 resamples)), not resolved: Fs = Fc written
# Fs-: breakaway level 0.1877 V [0.1302, 0.2443] (percentile bootstrap over the stuck stretches (2000 resamples)), not resolved: Fs = Fc written
friction_compensator:
  ros__parameters:
    coulomb:
      fc_dir: [0.24721610247408177, 0.19777183208225546]
    stiction:
      fs_dir: [0.24721610247408177, 0.19777183208225546]
    lugre:
      alpha0_dir: [0.24721610247408177, 0.19777183208225546]
      alpha1_dir: [0.0, 0.0]
