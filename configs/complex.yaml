# Complex scenario (paper Section 5.1): 10 arms, 8 targets (Tasks 1-8), high obstacle density.
env:
  name: complex
  n_arms: 10
  n_targets: 8
  mount_spacing: 0.2
  target_tolerance: 0.05
  target_jitter: 0.01
  obstacles: {count: 12, radius_min: 0.03, radius_max: 0.06, clearance: 0.03}
  schedule: {control_steps: 4, time_window: 120, latency: 1}
