# The paper's setting: real datasets (set the roots), the paper's image sizes (section 4.1).
flavour: paper
# A GPU or an error naming `device` (never a silent fall-back to weeks on the CPU); check-config accepts it
# on a submit host without a GPU.
device: cuda
datasets:
  vigor: {root: /path/to/VIGOR, labels: corrected}
  cvusa: {root: /path/to/CVUSA}
  cvact: {root: /path/to/CVACT}
prepare:
  val_fraction: 0.0   # the paper trains on its full training splits: no validation split is carved
  sizes:
    vigor: {aerial_px: 384, pano_size: [384, 768], stage2_m_per_px: 0.168}
    cvusa: {aerial_px: 384, pano_size: [140, 768], stage2_m_per_px: 0.530}
    cvact: {aerial_px: 384, pano_size: [140, 768], stage2_m_per_px: 0.190, pano_band_deg: null}  # whole panoramas
  cross_dataset_m_per_px: 0.190
model:
  # grad_checkpointing: true fits batch 128 of ConvNeXt-B at 384 px on smaller GPUs (same results, ~1/3 slower)
  backbone: {name: convnext_base.fb_in22k_ft_in1k_384, pretrained: true, depths: null, dims: null,
             ls_init_value: null, grad_checkpointing: false, weights_dir: weights, input_norm: dataset,
             instance_norm_stages: []}
  stage1_dims: null                # both stages ConvNeXt-B
  # weights_dir: `snakemake weights` (a local rule, on the submit host) downloads them once;
  # training jobs load weights/<name>.pth and never touch the network.
  stage2:
    stride: 8
    channels: {"4": 128, "8": 32, "16": 8}
    pano_stride: 8
    pano_channels: 256
    depth_bins: 32
    l_B: {vigor: 19, cvusa: 48, cvact: 48}
    n_t: {vigor: 28, cvusa: 1, cvact: 1}
    n_theta_unknown: 32
    temperature: 0.01
    normalize: global            # both maps L2-normalised globally, as the paper states
eval: {prior_temperature: null,   # the prior at the temperature stage 1 was trained at (the paper's 0.01)
       pose_temperature: null}    # the pose read off at the training temperature (the paper's)
pretrain: {enabled: false}        # the paper's backbones start from timm's ImageNet weights
train:
  num_workers: 8
  validate: false                  # no validation split (prepare.val_fraction 0), no per-epoch curves
  init_unknown_from_known: false   # the paper trains every setting from the ImageNet weights
  # Mining from the first epoch (GPS, then embeddings; stage 2 by the stage-1 embeddings), as the paper.
  stage1: {epochs: 40, random_epochs: 0, batch_size: 128, lr: 1.0e-3, warmup_epochs: 1, mining_every: 2,
           temperature: 0.01, rotate_augmentation: true}
  stage2: {epochs: 20, random_epochs: 0, batch_size: 18, lr: 1.0e-4, warmup_epochs: 1}
