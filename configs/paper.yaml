# The paper's setting (Shen et al., IJCAI 2026): 128 px frames (16x16x4 SD-VAE latents),
# random-trajectory sampling, 500 trajectories per scene.
robot:
  image_size: 128
  fov_deg: 90.0
collect:
  trajectories: 500
  max_steps: 120
data:
  context: 1
  horizon: 11
  sampling: random
  max_offset: 20
objective:
  d_min: 0.0078125  # 1/128: the paper's and the official shortcut code's seven levels
  loss_space: velocity
model:
  name: unet3d-paper
  codec: sd-vae  # needs the weights locally: a directory, or an already populated Hugging Face cache
  codec_options:
    pretrained: stabilityai/sd-vae-ft-ema
