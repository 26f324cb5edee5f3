# Complex scenario (paper Section 5.1): 10 arms, 8 targets (Tasks 1-8), high obstacle density.
# mount_spacing 0.15 and target_cross 1.0: mounts 15 cm apart and every work point beside or behind
# a neighbour, so that arms reach across one another.
# kappa_max 20 1/m: arms bend down to a 5 cm radius and can hook around one another.
env:
  name: complex
  n_arms: 10
  n_targets: 8
  mount_spacing: 0.15
  target_tolerance: 0.05
  target_jitter: 0.01
  target_cross: 1.0
  target_cross_spread: 0.15
  physics: {kappa_max: 20.0}
  obstacles: {count: 12, radius_min: 0.03, radius_max: 0.06, clearance: 0.03}
  schedule: {control_steps: 4, time_window: 120, latency: 1}
