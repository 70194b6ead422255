# A larger VIGOR-like world (32 x 32 tiles per city: 5,906 panoramas, 4,096 aerials; CVUSA / CVACT with
# 1,500 training pairs, fewer than the default) over the default's models and epochs. With the previous default's settings
# (1,244 panoramas and 30 epochs there) it was the config that showed C-BEV above the baseline on VIGOR:
#   snakemake -j2 table1 table4 --configfile config/synthetic_large.yaml
flavour: synthetic_large
synthetic:
  vigor: {tiles_per_side: 32, panos_per_region: 2, aerial_px: 128, pano_size: [128, 256]}
  cvusa: {n_train: 1500, n_test: 400, aerial_px: 128, pano_size: [64, 352]}
  cvact: {n_train: 1500, n_val: 400, n_test: 600, aerial_px: 128, pano_size: [128, 256]}
