# A larger synthetic run for the paper's qualitative claims on VIGOR: 4.6 x the VIGOR-like panoramas of
# the default (32 x 32 tiles per city, 5,906 panoramas, 4,096 aerials), the default's models and epochs.
# With the default's 1,244 panoramas both stages memorise their ~540 training pairs (a 150-epoch
# stage 2 reaches in-batch R@1 1.0 and stays at chance on the test places); with these it generalises.
#   snakemake -j2 table1 table4 --configfile config/config.yaml config/synthetic_large.yaml
# (the 8 VIGOR trainings and 4 evaluations behind Tables 1 and 4: about 35 minutes on 2 CPU cores;
# the whole paper with this config, `tables`, takes several hours there and minutes on one GPU).
flavour: synthetic_large
synthetic:
  vigor: {tiles_per_side: 32, panos_per_region: 2, aerial_px: 128, pano_size: [128, 256]}
  cvusa: {n_train: 1500, n_test: 400, aerial_px: 128, pano_size: [64, 352]}
  cvact: {n_train: 1500, n_val: 400, n_test: 600, aerial_px: 128, pano_size: [128, 256]}
