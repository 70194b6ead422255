# A larger synthetic run for the paper's qualitative claims: about 2.4x the VIGOR-like panoramas
# (24 x 24 tiles per city) and 2x the epochs. Several hours on 2 CPU cores; minutes on one GPU.
flavour: synthetic_large
synthetic:
  vigor: {tiles_per_side: 24, panos_per_region: 2, aerial_px: 128, pano_size: [128, 256]}
  cvusa: {n_train: 1500, n_test: 400, aerial_px: 128, pano_size: [64, 352]}
  cvact: {n_train: 1500, n_val: 400, n_test: 600, aerial_px: 128, pano_size: [128, 256]}
train:
  stage1: {epochs: 60}
  stage2: {epochs: 60}
