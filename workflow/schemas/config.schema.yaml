$schema: "https://json-schema.org/draft/2020-12/schema"
description: cbev configuration (config/config.yaml and its overlays)
# Every key has a description: config/README.md is rendered from them (python -m cbev config-doc).
type: object
additionalProperties: false
$defs:
  root: {type: ["string", "null"], description: "the dataset's folder as distributed; null: the embedded synthetic world"}
  posint: {type: integer, minimum: 1}
  size2:
    type: array
    items: {type: integer, minimum: 1}
    minItems: 2
    maxItems: 2
  sizes:
    type: object
    additionalProperties: false
    required: [aerial_px, pano_size, stage2_m_per_px]
    properties:
      aerial_px: {$ref: "#/$defs/posint", description: "side of the prepared aerials in pixels"}
      stage2_aerial_px:
        $ref: "#/$defs/posint"
        description: "side of stage 2's aerials in pixels when it differs from aerial_px (stage 1's and Table 6's metric-size array keep aerial_px); unset: aerial_px"
      pano_size: {$ref: "#/$defs/size2", description: "(height, width) of the prepared panoramas in pixels"}
      pano_band_deg:
        type: [number, "null"]
        exclusiveMinimum: 0
        exclusiveMaximum: 90
        description: "full equirectangular panoramas (2:1) are first cut to +-this many degrees of elevation about the horizon, then resized to pano_size; unset or null: the whole panorama"
      stage2_m_per_px:
        type: number
        exclusiveMinimum: 0
        description: "stage 2's aerials: resized to this many metres per pixel, then centre-cropped or padded to stage2_aerial_px (else aerial_px)"
  per_dataset_int:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor: {$ref: "#/$defs/posint"}
      cvusa: {$ref: "#/$defs/posint"}
      cvact: {$ref: "#/$defs/posint"}
  per_setting_int:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor: {$ref: "#/$defs/posint"}
      cvusa: {$ref: "#/$defs/posint"}
      cvact: {$ref: "#/$defs/posint"}
      vigor-same: {$ref: "#/$defs/posint"}
      vigor-cross: {$ref: "#/$defs/posint"}
  stage_list:
    type: array
    items: {type: string, enum: [stage1, stage2]}
    uniqueItems: true
  per_setting_bool:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor: {type: boolean}
      cvusa: {type: boolean}
      cvact: {type: boolean}
      vigor-same: {type: boolean}
      vigor-cross: {type: boolean}
  fraction: {type: number, minimum: 0, maximum: 1}
  per_setting_fraction:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor: {$ref: "#/$defs/fraction"}
      cvusa: {$ref: "#/$defs/fraction"}
      cvact: {$ref: "#/$defs/fraction"}
      vigor-same: {$ref: "#/$defs/fraction"}
      vigor-cross: {$ref: "#/$defs/fraction"}
  train_stage:
    type: object
    additionalProperties: false
    required: [epochs, batch_size, lr, weight_decay, warmup_epochs, mining_every, label_smoothing,
               min_distance_m, checkpoint_every]
    properties:
      epochs:
        description: "training epochs: one count, or one per dataset (a vigor-same / vigor-cross key overrides vigor for that benchmark)"
        oneOf:
          - {$ref: "#/$defs/posint"}
          - {$ref: "#/$defs/per_setting_int"}
      unknown_epochs:
        default: null
        description: "epochs of an unknown-orientation training that starts from its known-orientation twin (train.init_unknown_from_known): one count, or one per dataset (vigor-same / vigor-cross keys override vigor); null: epochs"
        oneOf:
          - {type: "null"}
          - {$ref: "#/$defs/posint"}
          - {$ref: "#/$defs/per_setting_int"}
      batch_size: {type: integer, minimum: 2, description: "pairs per batch (the global batch under torchrun)"}
      lr: {type: number, exclusiveMinimum: 0, description: "AdamW's peak learning rate (cosine decay after the warm-up)"}
      weight_decay: {type: number, minimum: 0, description: "AdamW's weight decay"}
      warmup_epochs: {type: number, minimum: 0, description: "epochs of linear warm-up to lr"}
      mining_every: {$ref: "#/$defs/posint", description: "epochs between two recomputations of the hard-negative neighbours"}
      label_smoothing: {type: number, minimum: 0, exclusiveMaximum: 1, description: "label smoothing of the symmetric InfoNCE loss"}
      temperature: {type: number, exclusiveMinimum: 0, description: "stage 1 only (required there): the InfoNCE temperature; stage 2's is model.stage2.temperature"}
      min_distance_m: {type: number, minimum: 0, description: "negatives closer than this to the query are dropped from its batch (Table 7's 50 m)"}
      checkpoint_every: {$ref: "#/$defs/posint", description: "epochs between two resumable checkpoints"}
      random_epochs: {type: integer, minimum: 0, default: 0, description: "epochs of random batches before hard-negative mining starts"}
      rotate_augmentation:
        default: true
        description: "rotate both views of a training pair by a random multiple of 90 deg (stage 1 also flips them), as the paper does; false: north-up pairs (an unknown-orientation panorama still gets a random heading). One boolean, or one per dataset (vigor-same / vigor-cross keys override vigor)"
        oneOf:
          - type: boolean
          - {$ref: "#/$defs/per_setting_bool"}
      shift_augmentation:
        default: 0
        description: "translate each training aerial (zero fill) so that its camera lands at a uniform point of the centred square of this fraction of the aerial's side (VIGOR's positives hold the camera in the central half: 0.5); 0 off. One fraction, or one per dataset (vigor-same / vigor-cross keys override vigor)"
        oneOf:
          - {$ref: "#/$defs/fraction"}
          - {$ref: "#/$defs/per_setting_fraction"}
      colour_jitter:
        type: number
        minimum: 0
        maximum: 0.5
        default: 0
        description: "strength s of a colour jitter drawn for each view on its own (brightness, contrast, saturation x U(1-s, 1+s), hue +-s turn); 0 off"
required: [flavour, seed, seeds, device, data_dir, datasets, synthetic, prepare, protocol, model, pretrain, train,
           eval, compare, claims]
properties:
  flavour:
    type: string
    enum: [synthetic, smoke, paper, synthetic_seeds, synthetic_fine]
    description: "what the run is, recorded in every result row; selects tests/expected/<flavour>.csv for `snakemake compare`"
  seed: {type: integer, minimum: 0, description: "the data's seed (the validation split) and the default run's"}
  seeds:
    type: array
    items: {type: integer, minimum: 0}
    minItems: 1
    uniqueItems: true
    description: "each training and evaluation runs once per seed; tables show mean ± std over them"
  device: {type: string, enum: [auto, cpu, cuda], description: "where models run; auto: the GPU when one is usable (logged), else the CPU; cuda: an error without a GPU"}
  data_dir: {type: string, description: "generated and prepared data live here"}
  datasets:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    description: "where each dataset is"
    properties:
      vigor:
        type: object
        additionalProperties: false
        required: [root, labels]
        properties:
          root: {$ref: "#/$defs/root"}
          labels: {type: string, enum: [corrected, original], description: "VIGOR's corrected labels (splits__corrected) or the original ones"}
      cvusa:
        type: object
        additionalProperties: false
        required: [root]
        properties: {root: {$ref: "#/$defs/root"}}
      cvact:
        type: object
        additionalProperties: false
        required: [root]
        properties: {root: {$ref: "#/$defs/root"}}
  synthetic:
    type: object
    additionalProperties: false
    required: [seed, vigor, cvusa, cvact]
    description: "the embedded synthetic world, written in each dataset's real format where its root is null"
    properties:
      seed: {type: integer, minimum: 0, description: "the world's seed"}
      vigor:
        type: object
        additionalProperties: false
        required: [tiles_per_side, panos_per_region, aerial_px, pano_size]
        properties:
          tiles_per_side: {type: integer, minimum: 3, description: "aerial tiles per side of each of the four cities"}
          panos_per_region: {$ref: "#/$defs/posint", description: "panoramas drawn in each tile's central quarter"}
          aerial_px: {$ref: "#/$defs/posint", description: "side of the written aerials in pixels"}
          pano_size: {$ref: "#/$defs/size2", description: "(height, width) of the written panoramas"}
          style_jitter:
            type: number
            minimum: 0
            maximum: 0.9
            default: 0
            description: "vary each city's style by this strength (palettes, surfaces, grid angle, blocks, heights; 0: the hand-set styles); meant for the pretraining world (pretrain.vigor)"
          style_overrides:
            type: object
            propertyNames: {enum: [Chicago, NewYork, SanFrancisco, Seattle]}
            additionalProperties:
              type: object
              additionalProperties: {type: [number, boolean, array]}
            description: "per city, style parameters (fields of cbev/data/synthetic/styles.py's Style, e.g. street_tree_prob) that replace the hand-set ones; ranges as [min, max], colours as [r, g, b] in 0-1"
          districts:
            type: object
            additionalProperties: false
            required: [cities, styles, size_m]
            description: "build the named cities of districts of many street structures (cbev/data/synthetic/districts.py); meant for the pretraining world (pretrain.vigor)"
            properties:
              cities: {type: array, items: {enum: [Chicago, NewYork, SanFrancisco, Seattle]}, description: "cities made of districts"}
              styles: {$ref: "#/$defs/posint", description: "structural styles per city, each drawn from a broad family with the city's own materials"}
              size_m: {type: number, exclusiveMinimum: 0, description: "spacing of the district centres, metres"}
      cvusa:
        type: object
        additionalProperties: false
        required: [n_train, n_test, aerial_px, pano_size]
        properties:
          n_train: {$ref: "#/$defs/posint", description: "training pairs"}
          n_test: {$ref: "#/$defs/posint", description: "test pairs"}
          aerial_px: {$ref: "#/$defs/posint", description: "side of the written aerials in pixels"}
          pano_size: {$ref: "#/$defs/size2", description: "(height, width) of the written panoramas (CVUSA's cropped band)"}
      cvact:
        type: object
        additionalProperties: false
        required: [n_train, n_val, n_test, aerial_px, pano_size]
        properties:
          n_train: {$ref: "#/$defs/posint", description: "training pairs"}
          n_val: {$ref: "#/$defs/posint", description: "CVACT-Val test pairs"}
          n_test: {$ref: "#/$defs/posint", description: "CVACT-Test pairs"}
          aerial_px: {$ref: "#/$defs/posint", description: "side of the written aerials in pixels"}
          pano_size: {$ref: "#/$defs/size2", description: "(height, width) of the written panoramas"}
  prepare:
    type: object
    additionalProperties: false
    required: [val_fraction, val_block_m, sizes, cross_dataset_m_per_px]
    description: "preprocessing into the arrays the models read"
    properties:
      val_fraction: {type: number, minimum: 0, exclusiveMaximum: 1, description: "share of the training locations held out for validation; 0: none"}
      val_block_m: {type: number, exclusiveMinimum: 0, description: "side of the spatial blocks that go to validation whole (metres)"}
      val_by:
        type: object
        additionalProperties: false
        description: "per benchmark, how its validation queries are drawn: block (whole spatial blocks, unseen places; the default) or panorama (single training queries, whose aerials other training queries keep, as VIGOR same-area's test panoramas do)"
        properties:
          same: {enum: [block, panorama]}
          cross: {enum: [block, panorama]}
          main: {enum: [block, panorama]}
          val: {enum: [block, panorama]}
          test: {enum: [block, panorama]}
      cross_dataset_m_per_px: {type: number, exclusiveMinimum: 0, description: "the common metric pixel size of Table 6's baseline* / C-BEV* (metres per pixel)"}
      sizes:
        type: object
        additionalProperties: false
        required: [vigor, cvusa, cvact]
        description: "sizes of each dataset's prepared arrays"
        properties:
          vigor: {$ref: "#/$defs/sizes"}
          cvusa: {$ref: "#/$defs/sizes"}
          cvact: {$ref: "#/$defs/sizes"}
  protocol:
    type: object
    additionalProperties: false
    required: [r1p_convention]
    description: "the evaluation protocol's conventions"
    properties:
      r1p_convention: {type: string, enum: [sample4geo, vigor], description: "R@1%'s k: sample4geo floor(R / 100), vigor int(0.01 R) + 1"}
  model:
    type: object
    additionalProperties: false
    required: [backbone, stage2]
    description: "the encoders and C-BEV's geometry"
    properties:
      backbone:
        type: object
        additionalProperties: false
        required: [name, pretrained]
        description: "the timm ConvNeXt of every encoder"
        properties:
          name: {type: string, description: "a timm model name"}
          pretrained: {type: boolean, description: "start from timm's pretrained weights (the paper: convnext_base.fb_in22k_ft_in1k_384)"}
          depths: {type: ["array", "null"], items: {$ref: "#/$defs/posint"}, minItems: 4, maxItems: 4, default: null, description: "blocks per ConvNeXt stage; null: the model's own"}
          dims: {type: ["array", "null"], items: {$ref: "#/$defs/posint"}, minItems: 4, maxItems: 4, default: null, description: "channels per ConvNeXt stage; null: the model's own"}
          drop_path_rate: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0, description: "timm's stochastic depth: a block's residual branch is dropped in training with a probability rising linearly over the blocks to this rate; 0 off"}
          ls_init_value: {type: ["number", "null"], exclusiveMinimum: 0, default: null, description: "initial layer scale of every block; null: timm's 1e-6"}
          weights_dir:
            type: ["string", "null"]
            default: null
            description: "folder of local pretrained weights (<name>.pth, written by `snakemake weights`); null: timm downloads on first use"
          grad_checkpointing:
            type: boolean
            default: false
            description: "timm's activation checkpointing (set_grad_checkpointing): less GPU memory, more compute"
          input_norm:
            type: string
            enum: [dataset, image]
            default: dataset
            description: "dataset: the fixed ImageNet mean and std (the timm convention, the paper); image: besides, each input image standardised per channel over its own pixels"
          instance_norm_stages:
            type: array
            items: {type: integer, minimum: 0, maximum: 3}
            uniqueItems: true
            default: []
            description: "ConvNeXt stages whose outputs get the first half of their channels instance-normalised (IBN-Net); [] for none (the paper)"
      stage1_dims: {type: ["array", "null"], items: {$ref: "#/$defs/posint"}, minItems: 4, maxItems: 4, default: null, description: "channels per ConvNeXt stage of stage 1 (the baseline) alone; null: model.backbone.dims"}
      stage2:
        type: object
        additionalProperties: false
        required: [stride, channels, pano_stride, pano_channels, depth_bins, l_B, n_t, n_theta_unknown, temperature,
                   normalize]
        description: "C-BEV's maps and matching"
        properties:
          stride: {type: integer, enum: [4, 8, 16, 32], description: "stride of F_A and F_B (Table 3 ablates it)"}
          channels:
            type: object
            additionalProperties: false
            patternProperties: {"^(4|8|16|32)$": {$ref: "#/$defs/posint"}}
            description: "channels c of F_A / F_B for each stride"
          pano_stride: {type: integer, enum: [4, 8, 16, 32], description: "stride of the panorama features F_P"}
          pano_channels: {$ref: "#/$defs/posint", description: "channels of F_P"}
          pano_max_stride: {type: integer, enum: [4, 8, 16, 32], default: 32, description: "stride of the deepest ConvNeXt stage fused into F_P (at least pano_stride); 32: all of them"}
          depth_bins: {$ref: "#/$defs/posint", description: "depth bins d of the polar BEV"}
          l_B: {$ref: "#/$defs/per_dataset_int", description: "side of the BEV map F_B in cells, per dataset"}
          n_t: {$ref: "#/$defs/per_dataset_int", description: "translation hypotheses per axis, per dataset"}
          n_theta_unknown: {$ref: "#/$defs/posint", description: "heading hypotheses with unknown orientation (known: 1)"}
          temperature: {type: number, exclusiveMinimum: 0, description: "pose logits = S / temperature, in training and in the retrieval score"}
          normalize:
            type: string
            enum: [global, cell]
            description: "F_A / F_B normalisation: each map as a whole (global), or each cell's vector first (cell)"
  pretrain:
    type: object
    additionalProperties: false
    required: [enabled, stages, seed, benchmark, stage1, stage2]
    description: the synthetic stand-in for pretrained backbone weights (one model per stage on a world of its own)
    properties:
      enabled: {type: boolean, description: "train the pretraining models and start trainings from them"}
      stages:
        description: "the stages whose trainings start from a pretraining model (the others start from nothing): one list, or one per dataset (a vigor-same / vigor-cross key overrides vigor for that benchmark)"
        oneOf:
          - {$ref: "#/$defs/stage_list", minItems: 1}
          - type: object
            additionalProperties: false
            required: [vigor, cvusa, cvact]
            properties:
              vigor: {$ref: "#/$defs/stage_list"}
              cvusa: {$ref: "#/$defs/stage_list"}
              cvact: {$ref: "#/$defs/stage_list"}
              vigor-same: {$ref: "#/$defs/stage_list"}
              vigor-cross: {$ref: "#/$defs/stage_list"}
      seed: {type: integer, minimum: 0, description: seed of the pretraining world (differ from synthetic.seed)}
      benchmark: {type: string, enum: [same, cross], description: "the pretraining world's split trained on (cross: its two training-style cities only)"}
      vigor: {type: object, default: {}, description: "overrides of synthetic.vigor for the pretraining world"}
      stage1: {type: object, description: "overrides of train.stage1 for the pretraining run"}
      stage2: {type: object, description: "overrides of train.stage2 for the pretraining run"}
  train:
    type: object
    additionalProperties: false
    required: [num_workers, launcher, init_unknown_from_known, validate, val_queries, stage1, stage2]
    description: "both stages' training"
    properties:
      num_workers: {type: integer, minimum: 0, description: "DataLoader worker processes (0: in the training process)"}
      validate:
        type: boolean
        description: log validation metrics per epoch (val_r1, val_median_m); nothing is selected on them
      val_queries:
        type: integer
        minimum: 2
        description: stage 2's fixed validation subset, and the number of aerials each of its queries is ranked among
      init_unknown_from_known:
        type: boolean
        description: start each unknown-orientation training from the weights of its known-orientation twin
      launcher:
        type: string
        # Interpolated into the shell unquoted (it is a command with options): option tokens of safe
        # characters only, so that `torchrun ; anything` or a `$(...)` cannot pass.
        pattern: "^(python|torchrun( [A-Za-z0-9_=.:,/+-]+)*)$"
        description: "python, or torchrun with its options (e.g. torchrun --standalone --nproc_per_node 4)"
      stage1: {$ref: "#/$defs/train_stage", description: "stage 1 (the vector baseline)"}
      stage2: {$ref: "#/$defs/train_stage", description: "stage 2 (C-BEV)"}
  eval:
    type: object
    additionalProperties: false
    required: [k, ks, prior_temperature, pose_temperature, rerank_chunk]
    description: "evaluation"
    properties:
      k: {$ref: "#/$defs/posint", description: "stage-1 candidates C-BEV reranks"}
      ks: {type: array, items: {$ref: "#/$defs/posint"}, minItems: 1, description: "Table 3's ablation of k (capped at the number of references)"}
      prior_temperature:
        oneOf:
          - {type: number, exclusiveMinimum: 0}
          - {type: "null"}
          - {const: validation}
        description: "the stage-1 log prior's temperature: a number; null: train.stage1.temperature; validation: fitted on the validation queries"
      pose_temperature:
        oneOf:
          - {type: number, exclusiveMinimum: 0}
          - {type: "null"}
        description: "temperature of the softmax over the pose hypotheses whose weighted mean is the pose; null: model.stage2.temperature (the paper's readout)"
      rerank_chunk: {$ref: "#/$defs/posint", description: "queries per reranking batch"}
  compare:
    type: object
    additionalProperties: false
    required: [paper, expected]
    description: "tolerances of `snakemake compare`"
    properties:
      paper:
        type: object
        additionalProperties: false
        required: [recall, position_m, orientation_deg, side_m]
        description: tolerances against the paper's numbers, per kind of metric
        properties:
          recall: {type: number, minimum: 0, description: "percentage points (R@k, R@1%, hit rate)"}
          position_m: {type: number, minimum: 0, description: "metres (mean / median translation error)"}
          orientation_deg: {type: number, minimum: 0, description: "degrees (mean / median orientation error)"}
          side_m: {type: number, minimum: 0, description: "metres (Table 5 aerial side lengths)"}
      expected:
        type: number
        minimum: 0
        description: absolute tolerance against tests/expected/<flavour>.csv
      spread_sd:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: "null, or k: a cell within k sd of its mean over the seeds of tests/expected/<flavour>_seeds.csv is SPREAD (not a failure)"
  claims:
    type: object
    additionalProperties: false
    required: [position_fraction_of_centre, heading_deg, mindist_relative_change, sd_factor, fair_baseline]
    description: thresholds of `snakemake claims` (tables/claims.md), the choices in the paper's claims
    properties:
      position_fraction_of_centre:
        type: number
        exclusiveMinimum: 0
        description: "Table 4: C-BEV's median position error must be below this fraction of the aerial-centre guess's"
      heading_deg:
        type: number
        exclusiveMinimum: 0
        description: "Table 4: C-BEV's median heading error with unknown orientation must be below this (degrees)"
      mindist_relative_change:
        type: number
        exclusiveMinimum: 0
        description: "Table 7: a 50 m minimum distance must change the median position error by less than this fraction of its 0 m value"
      sd_factor:
        type: number
        minimum: 0
        description: "several seeds: a claim holds only where the mean margin (paired by seed) exceeds this many standard deviations over the seeds"
      fair_baseline:
        type: object
        additionalProperties: false
        required: [last_fraction, max_rise]
        description: "the fair-baseline rule of `snakemake baselines` (tables/baselines.md): a stage-1 training has stopped rising when its validation R@1 rises over the last `last_fraction` of its epochs by less than `max_rise` of its last value"
        properties:
          last_fraction:
            type: number
            exclusiveMinimum: 0
            maximum: 1
            description: "the share of a training's last epochs the rule looks at (at least one epoch)"
          max_rise:
            type: number
            minimum: 0
            description: "the largest rise over that window, as a fraction of the last validation R@1, of a baseline that has stopped rising"
