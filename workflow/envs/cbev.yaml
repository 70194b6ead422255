# The pinned environment for `snakemake --sdm conda`: Python 3.11 plus environment.lock.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../environment.lock
      - -e ../..
