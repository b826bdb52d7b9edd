# CPU-sized settings: 64 px frames, a small collection, tiny models.
robot:
  image_size: 64
  fov_deg: 90.0
collect:
  scene: apartment-7
  trajectories: 40
  workers: 2
data:
  context: 1
  horizon: 11
  sampling: uniform
