# Default configuration: the embedded synthetic world, on CPU.
# Overlays (merged on top of this file with --configfile): config/smoke.yaml (tiny, for CI),
# config/paper.yaml (real datasets, the paper's sizes and hyperparameters).
# Every key is validated against workflow/schemas/config.schema.yaml before any job runs.
flavour: synthetic
seed: 0
device: auto            # auto | cpu | cuda
data_dir: data          # generated data and prepared arrays live here

datasets:
  vigor: {root: null, labels: corrected}   # root null = the synthetic VIGOR-like world
  cvusa: {root: null}
  cvact: {root: null}

synthetic:
  seed: 0
  vigor: {tiles_per_side: 16, panos_per_region: 2, aerial_px: 128, pano_size: [128, 256]}
  cvusa: {n_train: 600, n_test: 200, aerial_px: 128, pano_size: [64, 352]}
  cvact: {n_train: 600, n_val: 200, n_test: 300, aerial_px: 128, pano_size: [128, 256]}

prepare:
  val_fraction: 0.1       # share of training locations held out for validation (by spatial block)
  val_block_m: 150.0      # side of the spatial blocks that go to validation whole
  # Sizes of the prepared arrays. Stage 1: plain resize. Stage 2: metric resize to m_per_px, then
  # centre crop or pad to aerial_px. The synthetic sizes are the paper's divided by 6.
  sizes:
    vigor: {aerial_px: 64, pano_size: [64, 128], stage2_m_per_px: 1.008}
    cvusa: {aerial_px: 64, pano_size: [24, 128], stage2_m_per_px: 3.18}
    cvact: {aerial_px: 64, pano_size: [24, 128], stage2_m_per_px: 1.14}
  cross_dataset_m_per_px: 1.14   # Table 6's baseline* / C-BEV* (19.0 cm/px at paper scale)

protocol:
  r1p_convention: sample4geo      # sample4geo: k = floor(R / 100); vigor: k = int(0.01 R) + 1
