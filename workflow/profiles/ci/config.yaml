# CI: the smoke config (tiny synthetic world, tiny models), end to end on 2 cores.
configfiles:
  - config/smoke.yaml
cores: 2
rerun-incomplete: true
