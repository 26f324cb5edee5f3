# Medium scenario (paper Section 5.1): 6 arms, 6 targets (Tasks 1-6), medium obstacle density.
# mount_spacing 0.15 and target_cross 0.75: mounts 15 cm apart and three quarters of the work
# points beside or behind a neighbour, so that arms reach across one another.
# kappa_max 20 1/m: arms bend down to a 5 cm radius and can hook around one another.
env:
  name: medium
  n_arms: 6
  n_targets: 6
  mount_spacing: 0.15
  target_tolerance: 0.05
  target_jitter: 0.01
  target_cross: 0.75
  physics: {kappa_max: 20.0}
  obstacles: {count: 6, radius_min: 0.03, radius_max: 0.06, clearance: 0.03}
  schedule: {control_steps: 4, time_window: 100, latency: 1}
