$schema: "https://json-schema.org/draft/2020-12/schema"
description: cbev configuration (config/config.yaml and its overlays)
type: object
additionalProperties: false
$defs:
  root: {type: ["string", "null"], description: dataset root; null selects the synthetic world}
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
      aerial_px: {$ref: "#/$defs/posint"}
      pano_size: {$ref: "#/$defs/size2"}
      stage2_m_per_px: {type: number, exclusiveMinimum: 0}
  per_dataset_int:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor: {$ref: "#/$defs/posint"}
      cvusa: {$ref: "#/$defs/posint"}
      cvact: {$ref: "#/$defs/posint"}
  train_stage:
    type: object
    additionalProperties: false
    required: [epochs, batch_size, lr, weight_decay, warmup_epochs, mining_every, label_smoothing,
               min_distance_m, checkpoint_every]
    properties:
      epochs:
        description: "training epochs: one count, or one per dataset"
        oneOf:
          - {$ref: "#/$defs/posint"}
          - type: object
            additionalProperties: false
            required: [vigor, cvusa, cvact]
            properties:
              vigor: {$ref: "#/$defs/posint"}
              cvusa: {$ref: "#/$defs/posint"}
              cvact: {$ref: "#/$defs/posint"}
      batch_size: {type: integer, minimum: 2}
      lr: {type: number, exclusiveMinimum: 0}
      weight_decay: {type: number, minimum: 0}
      warmup_epochs: {type: number, minimum: 0}
      mining_every: {$ref: "#/$defs/posint"}
      label_smoothing: {type: number, minimum: 0, exclusiveMaximum: 1}
      temperature: {type: number, exclusiveMinimum: 0, description: stage 1 only}
      min_distance_m: {type: number, minimum: 0}
      checkpoint_every: {$ref: "#/$defs/posint"}
      random_epochs: {type: integer, minimum: 0, description: "epochs of random batches before hard-negative mining starts"}
      rotate_augmentation:
        description: "rotate both views of a training pair by a random multiple of 90 deg (stage 1 also flips them), as the paper does; false: north-up pairs (an unknown-orientation panorama still gets a random heading). One boolean, or one per dataset"
        oneOf:
          - type: boolean
          - type: object
            additionalProperties: false
            required: [vigor, cvusa, cvact]
            properties:
              vigor: {type: boolean}
              cvusa: {type: boolean}
              cvact: {type: boolean}
      colour_jitter:
        type: number
        minimum: 0
        maximum: 0.5
        description: "strength s of a colour jitter drawn for each view on its own (brightness, contrast, saturation x U(1-s, 1+s), hue +-s turn); 0 off"
required: [flavour, seed, seeds, device, data_dir, datasets, synthetic, prepare, protocol, model, pretrain, train,
           eval, compare, claims]
properties:
  flavour: {type: string, enum: [synthetic, smoke, paper, synthetic_seeds]}
  seed: {type: integer, minimum: 0}
  seeds: {type: array, items: {type: integer, minimum: 0}, minItems: 1, uniqueItems: true}
  device: {type: string, enum: [auto, cpu, cuda]}
  data_dir: {type: string}
  datasets:
    type: object
    additionalProperties: false
    required: [vigor, cvusa, cvact]
    properties:
      vigor:
        type: object
        additionalProperties: false
        required: [root, labels]
        properties:
          root: {$ref: "#/$defs/root"}
          labels: {type: string, enum: [corrected, original]}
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
    properties:
      seed: {type: integer, minimum: 0}
      vigor:
        type: object
        additionalProperties: false
        required: [tiles_per_side, panos_per_region, aerial_px, pano_size]
        properties:
          tiles_per_side: {type: integer, minimum: 3}
          panos_per_region: {$ref: "#/$defs/posint"}
          aerial_px: {$ref: "#/$defs/posint"}
          pano_size: {$ref: "#/$defs/size2"}
      cvusa:
        type: object
        additionalProperties: false
        required: [n_train, n_test, aerial_px, pano_size]
        properties:
          n_train: {$ref: "#/$defs/posint"}
          n_test: {$ref: "#/$defs/posint"}
          aerial_px: {$ref: "#/$defs/posint"}
          pano_size: {$ref: "#/$defs/size2"}
      cvact:
        type: object
        additionalProperties: false
        required: [n_train, n_val, n_test, aerial_px, pano_size]
        properties:
          n_train: {$ref: "#/$defs/posint"}
          n_val: {$ref: "#/$defs/posint"}
          n_test: {$ref: "#/$defs/posint"}
          aerial_px: {$ref: "#/$defs/posint"}
          pano_size: {$ref: "#/$defs/size2"}
  prepare:
    type: object
    additionalProperties: false
    required: [val_fraction, val_block_m, sizes, cross_dataset_m_per_px]
    properties:
      val_fraction: {type: number, minimum: 0, exclusiveMaximum: 1}
      val_block_m: {type: number, exclusiveMinimum: 0}
      cross_dataset_m_per_px: {type: number, exclusiveMinimum: 0}
      sizes:
        type: object
        additionalProperties: false
        required: [vigor, cvusa, cvact]
        properties:
          vigor: {$ref: "#/$defs/sizes"}
          cvusa: {$ref: "#/$defs/sizes"}
          cvact: {$ref: "#/$defs/sizes"}
  protocol:
    type: object
    additionalProperties: false
    required: [r1p_convention]
    properties:
      r1p_convention: {type: string, enum: [sample4geo, vigor]}
  model:
    type: object
    additionalProperties: false
    required: [backbone, stage2]
    properties:
      backbone:
        type: object
        additionalProperties: false
        required: [name, pretrained]
        properties:
          name: {type: string, description: a timm model name}
          pretrained: {type: boolean}
          depths: {type: ["array", "null"], items: {$ref: "#/$defs/posint"}, minItems: 4, maxItems: 4}
          dims: {type: ["array", "null"], items: {$ref: "#/$defs/posint"}, minItems: 4, maxItems: 4}
          ls_init_value: {type: ["number", "null"], exclusiveMinimum: 0}
          weights_dir:
            type: ["string", "null"]
            description: "folder of local pretrained weights (<name>.pth, written by `snakemake weights`); null: timm downloads on first use"
          grad_checkpointing:
            type: boolean
            description: "timm's activation checkpointing (set_grad_checkpointing): less GPU memory, more compute"
      stage2:
        type: object
        additionalProperties: false
        required: [stride, channels, pano_stride, pano_channels, depth_bins, l_B, n_t, n_theta_unknown, temperature,
                   normalize]
        properties:
          stride: {type: integer, enum: [4, 8, 16, 32]}
          channels:
            type: object
            additionalProperties: false
            patternProperties: {"^(4|8|16|32)$": {$ref: "#/$defs/posint"}}
          pano_stride: {type: integer, enum: [4, 8, 16, 32]}
          pano_channels: {$ref: "#/$defs/posint"}
          depth_bins: {$ref: "#/$defs/posint"}
          l_B: {$ref: "#/$defs/per_dataset_int"}
          n_t: {$ref: "#/$defs/per_dataset_int"}
          n_theta_unknown: {$ref: "#/$defs/posint"}
          temperature: {type: number, exclusiveMinimum: 0}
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
      enabled: {type: boolean}
      stages:
        type: array
        items: {type: string, enum: [stage1, stage2]}
        minItems: 1
        uniqueItems: true
        description: the stages whose trainings start from a pretraining model (the others start from nothing)
      seed: {type: integer, minimum: 0, description: seed of the pretraining world (differ from synthetic.seed)}
      benchmark: {type: string, enum: [same, cross]}
      vigor: {type: object, description: "overrides of synthetic.vigor for the pretraining world"}
      stage1: {type: object, description: "overrides of train.stage1 for the pretraining run"}
      stage2: {type: object, description: "overrides of train.stage2 for the pretraining run"}
  train:
    type: object
    additionalProperties: false
    required: [num_workers, launcher, init_unknown_from_known, validate, val_queries, stage1, stage2]
    properties:
      num_workers: {type: integer, minimum: 0}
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
      stage1: {$ref: "#/$defs/train_stage"}
      stage2: {$ref: "#/$defs/train_stage"}
  eval:
    type: object
    additionalProperties: false
    required: [k, ks, prior_temperature, pose_temperature, rerank_chunk]
    properties:
      k: {$ref: "#/$defs/posint"}
      ks: {type: array, items: {$ref: "#/$defs/posint"}, minItems: 1}
      prior_temperature:
        oneOf:
          - {type: number, exclusiveMinimum: 0}
          - {type: "null"}
          - {const: validation}
        description: "a number; null: train.stage1.temperature; validation: fitted on the validation queries"
      pose_temperature:
        oneOf:
          - {type: number, exclusiveMinimum: 0}
          - {type: "null"}
        description: "temperature of the softmax over the pose hypotheses whose weighted mean is the pose; null: model.stage2.temperature (the paper's readout)"
      rerank_chunk: {$ref: "#/$defs/posint"}
  compare:
    type: object
    additionalProperties: false
    required: [paper, expected]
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
  claims:
    type: object
    additionalProperties: false
    required: [position_fraction_of_centre, heading_deg, mindist_relative_change, sd_factor]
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
