# Default configuration: the embedded synthetic world, on CPU.
# Overlays (merged on top of this file with --configfile): config/smoke.yaml (tiny, for CI),
# config/paper.yaml (real datasets, the paper's sizes and hyperparameters).
# Every key is validated against workflow/schemas/config.schema.yaml before any job runs.
flavour: synthetic
seed: 0                 # data: validation split (the synthetic world has its own synthetic.seed)
seeds: [0]              # each training and evaluation runs once per seed; tables show mean ± std
device: auto            # auto | cpu | cuda
data_dir: data          # generated data and prepared arrays live here

datasets:
  vigor: {root: null, labels: corrected}   # root null = the synthetic VIGOR-like world
  cvusa: {root: null}
  cvact: {root: null}

synthetic:
  seed: 0
  # More panoramas per place and fewer epochs cost the same compute and generalise instead of memorising:
  # VIGOR 5,292 panoramas (2,337 same-area training pairs when validation held out blocks; 2 per region gave
  # 1,244 and 544), CVUSA / CVACT 2,400 training pairs (600 before). Measured: CVACT-Val test C-BEV R@1 84 %
  # (no prior) against 62.5 %.
  vigor:
    tiles_per_side: 16
    panos_per_region: 12
    aerial_px: 128
    pano_size: [128, 256]
    # San Francisco with Seattle's trees: the hand-set ones (9 m spacing, prob 0.35, 0.6 / 100 m2, canopy r
    # 1.8-3.0 m, top 6-9 m) gave it the fewest, smallest trees of the four, and the canopy is the cue both
    # views share whatever a city's materials. Measured, VIGOR cross-area known (R13's models), the pretraining
    # world's unseen San Francisco: C-BEV R@1 9.62 % against 0.64 % (its grid angle, materials, lots or heights
    # swapped instead: 0.36-1.03 %); Chicago unchanged (12.77 against 12.81 %).
    style_overrides:
      SanFrancisco: {street_tree_spacing_m: 8.0, street_tree_prob: 0.7, park_tree_per_100m2: 1.2,
                     canopy_radius_m: [2.5, 4.5], canopy_top_m: [8.0, 14.0]}
  cvusa: {n_train: 2400, n_test: 200, aerial_px: 128, pano_size: [64, 352]}
  cvact: {n_train: 2400, n_val: 200, n_test: 300, aerial_px: 128, pano_size: [128, 256]}

prepare:
  val_fraction: 0.1       # share of training locations held out for validation (by block, or as val_by says)
  val_block_m: 150.0      # side of the spatial blocks that go to validation whole
  # VIGOR same-area: single panoramas instead of blocks, because its test panoramas share their aerials with
  # training ones (the benchmark's definition) and held-out blocks do not. Measured, stage 1 (16 epochs, the
  # default and a 384-wide last stage): validation R@1 by panorama 5.7 / 10.6 % (test 5.4 / 10.0 %), by
  # block 0.65 / 0.65 %. Cross-area and the one-to-one benchmarks keep blocks (their tests are new places).
  val_by: {same: panorama}
  # Sizes of the prepared arrays. Stage 1: plain resize. Stage 2: metric resize to m_per_px, then
  # centre crop or pad to aerial_px. The synthetic sizes are the paper's divided by 6.
  sizes:
    vigor: {aerial_px: 64, pano_size: [64, 128], stage2_m_per_px: 1.008}
    cvusa: {aerial_px: 64, pano_size: [32, 176], stage2_m_per_px: 3.18}
    cvact: {aerial_px: 64, pano_size: [32, 176], stage2_m_per_px: 1.14, pano_band_deg: 32.7}
  cross_dataset_m_per_px: 1.14   # Table 6's baseline* / C-BEV* (19.0 cm/px at paper scale)
  # pano_band_deg (CVACT): its full panoramas cut to CVUSA's strips (+-32.7 deg about the horizon) before the
  # resize to CVUSA's pano_size, so that Table 6's two datasets share one vertical geometry (the paper resizes
  # the whole CVACT panorama, 2.75 x flatter than CVUSA's, which ImageNet-pretrained encoders absorb and ours
  # from nothing do not). Measured on R15's default run with the CVACT jobs rerun (200 queries each): Table 6's
  # baseline* against baseline R@1, CVUSA -> CVACT 57.5 against 11.0 % (whole panoramas: 4.5 against 7.0 %),
  # CVACT -> CVUSA 63.5 against 15.5 % (5.5 against 6.0 %); CVACT-Val's stage 1, validation R@1 68.3 % (56.8 %).

protocol:
  r1p_convention: sample4geo      # sample4geo: k = floor(R / 100); vigor: k = int(0.01 R) + 1

model:
  # timm ConvNeXt with small depths and widths, no pretrained weights (the paper: convnext_base.fb_in22k_ft_in1k_384).
  # ls_init_value 1: timm's 1e-6 layer scale suits fine-tuning; from scratch it keeps every block near zero.
  # input_norm image: each input image standardised per channel (the test cities' roofs and facades are brighter
  # as a whole than the training cities'). Measured, VIGOR cross-area known, the pretraining world's unseen
  # cities (6,324 queries, 1,152 aerials): C-BEV R@1 4.85 % against 3.49 % (3.89 -> 6.28 % without the prior).
  backbone: {name: convnext_atto, pretrained: false, depths: [1, 1, 2, 1], dims: [16, 32, 64, 96],
             ls_init_value: 1.0, input_norm: image}
  # Stage 1 (the baseline) with a 4 x wider last stage, chosen on the validation (stage 1, known orientation,
  # R@1 at the last epoch against the 96-wide one): VIGOR same-area (by panorama) 10.6 against 5.7 %, CVACT-Val
  # 56.8 against 47.3 %, CVUSA 15.0 against 7.1 %. C-BEV keeps model.backbone: with the wider last stage in
  # both stages (and its pretraining) C-BEV's validation R@1 fell from 56 to 39 %.
  stage1_dims: [16, 32, 64, 384]
  stage2:
    stride: 4                    # F_A / F_B stride (Table 3 ablates it)
    # c for each stride (the paper: 128 / 32 / 8 at 4 / 8 / 16). 32 at stride 4 (its pretraining too), measured on
    # VIGOR same-area validation (264 queries, 264 aerials, no prior): R@1 46.2 against 48.9 % known, 22.0 against
    # 22.7 % unknown orientation; median position 1.74 against 2.01 m known.
    channels: {"4": 16, "8": 8, "16": 4}
    pano_stride: 4               # F_P stride (the paper: 8)
    pano_channels: 32            # F_P channels (the paper: 256)
    depth_bins: 8                # d of the polar BEV
    # VIGOR: the paper's geometry at 4.03 m cells (28 x 1.344 m = +-18.1 m of translations, a 25.5 m BEV):
    # 10 translations reach +-18.1 m and cover the search region (+-16.1 to +-18.6 m); 8 reached +-14.1 m.
    l_B: {vigor: 7, cvusa: 16, cvact: 16}   # BEV side in cells (the paper: 19 / 48 / 48)
    n_t: {vigor: 10, cvusa: 1, cvact: 1}    # translations per axis (the paper: 28 / 1 / 1)
    n_theta_unknown: 16          # rotations tested with unknown orientation (the paper: 32)
    temperature: 0.01            # pose logits = S / temperature
    # cell: unit feature vector per cell, then the paper's global normalisation. With global alone, a window's
    # score grows with the energy it holds: matching the positive aerial's own pooled colours with themselves
    # finds the positive first for 13 % of the validation queries among 1,024 aerials; with cell, 100 %.
    normalize: cell

pretrain:
  # Stand-in for the paper's ImageNet-pretrained ConvNeXt (model.backbone.pretrained): one model per stage is
  # trained once on a VIGOR-like world of its own (world seed `seed`, synthetic.vigor with the `vigor`
  # overrides), on that world's `benchmark` training split ("cross": its two training-style cities only, so no
  # test city's style is seen), and every training of the stage that starts from nothing starts from its
  # weights (those that fit: another stride's heads start fresh). `stages` says which stages use it.
  # Measured (C-BEV, VIGOR same-area validation, 1,024 aerials, reranking all of them): from scratch R@1
  # 2.6 % and 6.5 m after 30 epochs (held-out R@1 stalls after 11: the 2,337 pairs are memorised);
  # pretrained on 2,337 pairs of another world, 10.4 % and 3.7 m; on 6,325 pairs (this world), 18.5 %, 2.4 m.
  enabled: true
  # stages: one list, or one per dataset (vigor-same / vigor-cross keys may override vigor). VIGOR's stage 1
  # starts from the stage-1 pretraining too (and trains 10 epochs, train.stage1.epochs), CVUSA's and CVACT's
  # from nothing. Measured (stage 1 at the last epoch, validation): VIGOR same-area (by panorama, 264 queries
  # among 1,024 aerials) R@1 15.2 % against 6.4 % from nothing after 16 epochs, median rank of the positive
  # 1.2 against 3.6 %; VIGOR cross-area on the unseen cities of `snakemake unseen_cities` (6,324 queries,
  # 1,152 aerials) baseline 0.11 % either way, C-BEV (mined and primed by it) 11.26 % (no prior 12.52 %)
  # against 11.13 % (13.00 %), in 171 instead of 316 s. The cross-area stage 1 stopped after 2 epochs (held-out
  # validation R@1 2.8 % after 1, 1.4 % after 2): unseen cities baseline 0.21 %, C-BEV 9.77 % (no prior 12.71 %)
  # against 0.16 %, 10.88 % (12.54 %) after 10 (measured on another host): the prior hurts more. From the stage-1 pretraining CVUSA and CVACT-Val fell
  # to 2.0 against 15.0 % and 29.2 against 56.8 % (R12, 7 epochs): it learns to tell its two cities apart.
  stages: {vigor: [stage1, stage2], cvusa: [stage2], cvact: [stage2]}
  seed: 1
  benchmark: cross
  vigor: {tiles_per_side: 24}
  stage1: {epochs: 10, random_epochs: 4}
  # 21 epochs (12 before): the cross-area C-BEV (known orientation) on the unseen cities (6,324 queries,
  # 1,152 aerials; validation, see `snakemake unseen_cities`) R@1 6.33 % (no prior 7.38 %), 3.52 m against
  # 5.08 % (6.50 %), 3.88 m after 12 epochs; the same number of steps on a world of 32 tiles per side (12
  # epochs of 1.8 x the pairs) gave 6.39 % (7.26 %), 3.67 m, and 8 epochs of it 3.81 %: steps, not pairs.
  stage2: {epochs: 21, random_epochs: 21}

train:
  num_workers: 0
  # How training jobs start: "python" (one process), or e.g. "torchrun --standalone --nproc_per_node 4"
  # for DDP over 4 GPUs (the contrastive loss then spans the global batch).
  launcher: python
  # Unknown-orientation trainings (both stages) start from the weights of the same setting's
  # known-orientation model (a curriculum; the paper trains them separately). From scratch on the
  # synthetic world, stage 2 with 16 rotations learns 4 x slower than with known orientation (in-batch
  # R@1 0.14 against 0.64 after 30 epochs, measured) and stays at chance on the test places.
  init_unknown_from_known: true
  # Per-epoch validation on the held-out split of the training queries (cbev/train/validation.py): log.csv
  # columns val_r1 (both stages) and val_median_m (stage 2). Stage 2 scores a fixed subset of val_queries
  # validation queries against a fixed set of val_queries training-area aerials; stage 1 all of them.
  validate: true
  # 128 (64 before): one query is 0.8 points of R@1. The models do not change with it (validation draws
  # no training randomness).
  val_queries: 128
  # The paper: batch 128 / 18, 40 / 20 epochs, lr 1e-3 / 1e-4, temperature 0.01 in both stages.
  # Stage 1 from (near) scratch: a cold temperature first drives every embedding to one point (the loss sits
  # at ln(batch) for epochs). Measured, 6 epochs from scratch, CVACT-Val validation R@1 among 243 aerials
  # (chance 0.4 %): T 0.05 0.4 %, 0.1 2.9 %, 0.2 4.5 %, 0.3 2.1 %; VIGOR same-area validation R@100 among
  # 1,024: 0.05 32.8 %, 0.1 39.0 %, 0.2 39.6 %. Stage 2 learns at the paper's 0.01.
  # random_epochs: random batches before hard-negative mining (GPS neighbours on random weights are the
  # query's own surroundings). Stage-2 epochs are few because every stage-2 training starts from its pretraining
  # (section pretrain): a pretrained stage 2's validation R@1 no longer rises after 5 of 8 epochs (measured).
  # Stage 2 then mines (2 random epochs of 8 gave 10.4 % against 7.8 % with 8 random, measured).
  # VIGOR's stage 1 from its pretraining (see pretrain.stages), 10 epochs: validation R@1 by panorama 14.4,
  # 15.2, 15.2 % over the last three (from nothing it took 16 epochs to reach 6.4 %, 7.2 at best).
  # CVUSA's and CVACT's from scratch, until their validation R@1 stops rising: CVACT-Val
  # validation R@1 6.2 % after 6 epochs, 19.3 % after 10, 38.7 % after 16 (37.9 % at epoch 13). CVUSA needs 44:
  # with 32 its validation R@1 (254 queries) still rose by 15 % of its value over the last fifth (13.4 -> 15.7 %
  # over epochs 26-32); with 44, 16.1 -> 17.3 % over epochs 36-44 (7 %: it has stopped rising).
  # On VIGOR it trains on north-up pairs (rotate_augmentation; the paper turns both views by k x 90 deg and
  # flips them): with the augmentation it does not even fit its training pairs (median rank of a training
  # query's positive among its city's 256 aerials 90 after 10 epochs, 2 without after 12; validation the same,
  # R@100 among 1,024 39.6 and 37.3 %). On CVACT-Val the augmentation helps: 19.3 % against 15.2 % (10 epochs).
  # unknown_epochs: an unknown-orientation stage 1 starts from its known twin (init_unknown_from_known). Its validation
  # R@1 is flat on VIGOR cross-area (held-out blocks, 145 queries: 0.0-2.1 % over 8 epochs, 0.0 % over the last
  # four), so 8 epochs; CVACT-Val still rises after 8
  # (1.2 % at 5, 3.3 % at 8, 4.1 % at 12, 3.7 % at 16; 243 queries), so 16. VIGOR same-area from its
  # pretrained known twin, 264 queries: with 8 epochs 10.6 -> 12.5 % over epochs 6-8 (a rise of 15 %), with 12
  # 11.7 -> 13.6 % over 10-12 (14 %), with 16 13.3 -> 12.1 % over 13-16: a plateau, so vigor-same trains 16.
  # CVUSA's (254 queries) rises slowly, so 32: with 8 1.97 -> 2.36 % over epochs 6-8 (a rise of 17 %), with 16
  # 1.6 -> 2.0 % over 13-16, with 32 2.8 -> 2.8 % over 26-32 (2.4-3.5 % from epoch 17); Table 6's metric-size
  # twin (aerial_cross) with 8 2.8 -> 2.0 % (it stopped by a fall of two queries, not a plateau), with 32
  # 0.4-2.8 % over the first 8 and 8.3 -> 8.3 % over 26-32 (7.1-8.3 % from epoch 24).
  # (Overlays merge maps key by key: one that sets unknown_epochs.vigor must set vigor-same too, or one number.)
  stage1: {epochs: {vigor: 10, cvusa: 44, cvact: 16},
           unknown_epochs: {vigor: 8, vigor-same: 16, cvusa: 32, cvact: 16},
           random_epochs: 3, batch_size: 32, lr: 1.0e-3, weight_decay: 0.01, warmup_epochs: 1,
           mining_every: 2, label_smoothing: 0.1, temperature: 0.2, min_distance_m: 0.0,
           checkpoint_every: 20, rotate_augmentation: {vigor: false, cvusa: true, cvact: true}}
  # Stage 2's temperature is model.stage2.temperature (it scales the pose logits inside the score).
  # CVUSA's stage 2 needs 10 epochs: validation R@1 (64 queries) known 39.1 % after 5 and rising (37.5 at
  # epoch 4), 59.4 % after 10 (56.3 at 8); unknown 15.6 % after 5, 40.6 % after 10 (40.6 at 8).
  # unknown_epochs: CVUSA's unknown-orientation stage 2 (from its known twin) still rises after 10: validation
  # R@1 (128 queries) 28.9 % after 10 (29.7 at 9), 39.8 % after 20 (39.1 at 16); 15-20 s an epoch.
  stage2: {epochs: {vigor: 5, cvusa: 10, cvact: 5}, unknown_epochs: {vigor: 5, cvusa: 20, cvact: 5},
           random_epochs: 2, batch_size: 32, lr: 1.0e-3, weight_decay: 0.01, warmup_epochs: 1,
           mining_every: 2, label_smoothing: 0.1, min_distance_m: 0.0, checkpoint_every: 20}

eval:
  # Stage-1 candidates reranked by C-BEV (the paper: 100, which its stage 1 almost always holds the positive
  # within). A from-scratch VIGOR stage 1 has R@100 37 % among 1,024 aerials: k 100 capped C-BEV's R@1 at
  # 12.0 % where k 1000 gave 18.5 % (validation, measured). Table 3 still ablates 10 / 100 / 1000.
  k: 1000
  ks: [10, 100, 1000]     # Table 3's ablation (capped at the number of references)
  # Stage-1 log prior = log_softmax(similarity / T). validation: T fitted on the validation queries when stage 1
  # finishes (cbev/train/calibration.py); null: train.stage1.temperature; or a number. At the training
  # temperature a VIGOR stage 1 near chance (validation R@1 0-1 %) lowered C-BEV's R@1 from 10.4 % to 7.8 %.
  prior_temperature: validation
  # The pose is the softmax-weighted mean of the hypotheses (the paper's readout) at this temperature; null:
  # model.stage2.temperature (0.01). With unknown orientation a model unsure of the heading spreads the
  # softmax over several headings, and their translations average towards the aerial's centre. Measured on
  # the validation queries of the training cities (VIGOR same / cross, median position error, m):
  # T 0.01: known 2.23 / 2.02, unknown 5.25 / 3.62; T 0.005: 2.16 / 2.11, 3.37 / 2.94; 0.0025: 2.31 / 2.18,
  # 3.28 / 2.83; the single best hypothesis: 2.40 / 2.35, 3.27 / 2.91.
  pose_temperature: 0.005
  rerank_chunk: 8         # queries per reranking batch

compare:
  # Tolerances of `snakemake compare` (cbev/report/compare.py): |ours - reference| within them is PASS.
  # Against the paper's numbers (flavour paper, real data), per kind of metric:
  paper: {recall: 1.0, position_m: 0.3, orientation_deg: 0.5, side_m: 0.5}   # points, m, deg, m
  # Against tests/expected/<flavour>.csv, absolute, every metric. A run is deterministic on one CPU, but
  # CPUs differ in the last bits of float arithmetic (AVX-512 against AVX2 kernels): the smoke run on an
  # AMD EPYC moved four pose errors of the numbers measured on an Intel Xeon by 1-3e-4 (the files keep four
  # decimals). 1e-3 is a thousandth of a point, metre or degree, far below what any change moves.
  expected: 1.0e-3
  # null: the exact comparison alone. A number k: a cell beyond `expected` but within k sd of its mean over
  # the seeds of tests/expected/<flavour>_seeds.csv is SPREAD, reported and not a failure. For a run on
  # another kind of CPU, which trains other models (`snakemake compare --configfile config/spread.yaml`).
  spread_sd: null

claims:
  # Thresholds of `snakemake claims` (cbev/report/claims.py), the choices in the paper's claims:
  position_fraction_of_centre: 0.333   # Table 4: median position error < this x the centre guess's
  heading_deg: 15.0                     # Table 4: median heading error (unknown orientation) < this
  mindist_relative_change: 0.25         # Table 7: |median error at 50 m - at 0 m| < this x at 0 m
  sd_factor: 2.0                        # several seeds: a mean difference must exceed this many sd
  # The fair-baseline rule (`snakemake baselines`, tables/baselines.md): over the last fifth of its epochs a
  # stage-1 training's validation R@1 rises by less than a tenth of its last value.
  fair_baseline: {last_fraction: 0.2, max_rise: 0.1}
