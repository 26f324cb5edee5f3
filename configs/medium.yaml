# Medium scenario (paper Section 5.1): 6 arms, 6 targets (Tasks 1-6), medium obstacle density.
env:
  name: medium
  n_arms: 6
  n_targets: 6
  mount_spacing: 0.2
  target_tolerance: 0.05
  target_jitter: 0.01
  obstacles: {count: 6, radius_min: 0.03, radius_max: 0.06, clearance: 0.03}
  schedule: {control_steps: 4, time_window: 100, latency: 1}
