# The synthetic default with three seeds per training and evaluation: tables show mean ± std.
flavour: synthetic_seeds
seeds: [0, 1, 2]
