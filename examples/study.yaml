# The paper's feature sub-sampling study (Sec. 5.3, Fig. 11): five runs per strategy,
# each trained from scratch, pixel-wise inference for all, on a simulated park walk.
# Runs as it stands, without any download (docs/studies.md):
#
#   wvn study examples/study.yaml --workers 2        # -> runs/study/study.md, loss_curves.png
#
configs:                                  # name -> preset, YAML file (relative to this file) or inline config
  slic: {extends: offline, inference: pixel}          # colour + texture features, SLIC superpixels
  random:                                             # the same features, 100 random pixels
    extends: offline
    subsampler: {name: random, params: {n: 100}}
    inference: pixel
  # With DINO weights (weights: hub, or a file: see docs/features.md), the paper's own three:
  # stego: paper-stego
  # dino-slic: {extends: paper-slic, inference: pixel}
  # dino-random: dino-random
seeds: [0, 1, 2, 3, 4]                    # each cell sets learning.seed
recordings:                               # name -> folder, or {sim: ...}: written once into OUT/recordings/NAME
  park: {sim: {seed: 0, duration: 60}}    # brings 24 held-out labelled views (OUT/recordings/park/heldout)
set: [runtime.overlays=0]                 # overrides for every cell
report: {loss_steps: [100, 300, 500]}     # the table's loss columns (training runs at 10 steps/s)
