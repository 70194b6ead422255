# Overlay for `snakemake compare` on another kind of CPU than the one the expected numbers come from: it trains
# other models, so cells differ by about as much as another seed's. A cell beyond compare.expected but within
# 2 sd of its mean over the seeds of tests/expected/<flavour>_seeds.csv is then SPREAD (reported, not a failure).
# snakemake compare --configfile config/spread.yaml
compare: {spread_sd: 2.0}
