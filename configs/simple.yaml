# Simple scenario (paper Section 5.1): 4 arms, 4 targets (Tasks 1-4), low obstacle density.
# mount_spacing 0.15 and target_cross 0.5: mounts 15 cm apart and half the work points beside or
# behind a neighbour, so that arms reach across one another.
# kappa_max 20 1/m: arms bend down to a 5 cm radius and can hook around one another.
env:
  name: simple
  n_arms: 4
  n_targets: 4
  mount_spacing: 0.15
  target_tolerance: 0.05
  target_jitter: 0.01
  target_cross: 0.5
  physics: {kappa_max: 20.0}
  obstacles: {count: 3, radius_min: 0.03, radius_max: 0.05, clearance: 0.03}
  schedule: {control_steps: 4, time_window: 80, latency: 1}
