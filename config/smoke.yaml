# Tiny overlay for CI: the whole DAG end to end in a few minutes on 2 cores.
flavour: smoke
synthetic:
  vigor: {tiles_per_side: 6, panos_per_region: 2, aerial_px: 64, pano_size: [64, 128]}
  cvusa: {n_train: 64, n_test: 32, aerial_px: 64, pano_size: [32, 176]}
  cvact: {n_train: 64, n_val: 32, n_test: 32, aerial_px: 64, pano_size: [64, 128]}
prepare:
  sizes:
    vigor: {aerial_px: 32, pano_size: [32, 64], stage2_m_per_px: 2.016}
    cvusa: {aerial_px: 32, pano_size: [16, 64], stage2_m_per_px: 6.36}
    cvact: {aerial_px: 32, pano_size: [16, 64], stage2_m_per_px: 2.28}
  cross_dataset_m_per_px: 2.28
