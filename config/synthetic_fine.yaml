# The synthetic default with VIGOR's stage-2 cells half as large: stage-2 aerials of 128 px at 0.504 m per
# pixel (64 px at 1.008 m in the default), so F_A is 32 x 32 cells of 2.02 m (the default 16 x 16 of 4.03 m;
# the paper 48 x 48 of 1.344 m), a BEV of 13 cells (26.2 m) and 19 translations per axis (+-18.1 m). Stage 1,
# the panoramas and CVUSA / CVACT are the default's. Its stage-2 pretraining runs at these sizes too.
# Slower than the default (VIGOR's stage-2 trainings and evaluations cost 1.5-3 x); see the README's
# deviations for what it measured.
flavour: synthetic_fine
prepare:
  sizes:
    vigor: {stage2_m_per_px: 0.504, stage2_aerial_px: 128}
model:
  stage2:
    l_B: {vigor: 13}
    n_t: {vigor: 19}
