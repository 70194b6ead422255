# Tiny overlay for CI: the whole DAG end to end in a few minutes on 2 cores.
flavour: smoke
synthetic:
  vigor: {tiles_per_side: 6, panos_per_region: 2, aerial_px: 64, pano_size: [64, 128]}
  cvusa: {n_train: 64, n_test: 32, aerial_px: 64, pano_size: [32, 176]}
  cvact: {n_train: 64, n_val: 32, n_test: 32, aerial_px: 64, pano_size: [64, 128]}
prepare:
  val_block_m: 40.0
  sizes:
    vigor: {aerial_px: 32, pano_size: [32, 64], stage2_m_per_px: 2.016}
    cvusa: {aerial_px: 32, pano_size: [32, 128], stage2_m_per_px: 6.36}
    cvact: {aerial_px: 32, pano_size: [32, 128], stage2_m_per_px: 2.28}
  cross_dataset_m_per_px: 2.28
model:
  backbone: {name: convnext_atto, pretrained: false, depths: [1, 1, 1, 1], dims: [8, 16, 16, 16]}
  stage1_dims: null
  stage2:
    stride: 4
    pano_stride: 4
    pano_channels: 8
    depth_bins: 4
    l_B: {vigor: 5, cvusa: 8, cvact: 8}
    n_t: {vigor: 4, cvusa: 1, cvact: 1}
    n_theta_unknown: 8
pretrain:
  vigor: {tiles_per_side: 6}
  stage1: {epochs: 2, random_epochs: 1}
  stage2: {epochs: 2, random_epochs: 1}
train:
  init_unknown_from_known: false   # keeps the smoke DAG's jobs independent (tests/test_workflow.py checks the other case)
  # One random epoch, one mined: CI runs both paths.
  stage1: {epochs: 2, random_epochs: 1, batch_size: 16, checkpoint_every: 5}
  stage2: {epochs: 2, random_epochs: 1, batch_size: 4, checkpoint_every: 5}
