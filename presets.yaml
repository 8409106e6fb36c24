# Named pipelines (presets). A config selects one with `extends: NAME` and overrides
# any key. Each preset names one plugin per slot with its params, plus the run
# parameters of SPEC sections 2-4 (the authors' release values, shared below).
# `wvn presets` lists them; `wvn config show NAME` prints one fully resolved.

release: &release
  score: {name: traction}            # SPEC section 2; constants: `wvn plugins`
  image_size: [224, 224]
  supervision:                       # SPEC section 3
    mode: distance
    d_sup: 0.1
    max_distance: 3.0
  mission: &release_mission
    d_mis: 0.2
    image_max_age: 30.0
    reprojection_range: 3.0
  learning: &release_learning        # SPEC section 4
    hidden: [256, 32]
    lr: 0.001
    w_trav: 0.03
    w_reco: 0.5
    batch_nodes: 8
    min_valid_nodes: 5
    confidence: gaussian
    k_sigma: 2.0
    target_fpr: 0.15
    train_rate: 10.0
  runtime:
    weight_sync_period: 5.0

presets:
  offline:
    <<: *release
    description: weight-free colour + texture features, SLIC segments, segment inference; needs no download (the embedded default)
    # chroma 'ratio': colour that a brighter or darker light leaves alone (wvn_builtins/backbones/multiscale.py)
    backbone: {name: multiscale, params: {chroma: ratio}}
    subsampler: {name: slic, params: {n_segments: 100, compactness: 10.0}}
    inference: {name: segment}
    # Departures from the release values, chosen on the dev worlds park and meadow only
    # (benchmarks/quality.py; docs/learning.md has the mechanism and the ablation):
    # - footprints label ground up to 12 m ahead instead of 3 m, so far ground is learned
    #   rather than flagged as unknown;
    # - the threshold's ROC pools the latest 20 batches (2 s of training), since one batch
    #   of 8 nodes moves it by ~0.15 from step to step;
    # - confidence from the distance to the nearest walked segment (a memory of 4096), not
    #   the reconstruction error: a terrain walked rarely but seen often unwalked keeps a
    #   low error, so its unwalked segments counted as sure negatives and pulled it to 0;
    # - confidence fitted over 20 batches and held at 1 up to the 0.9 quantile of the
    #   walked segments' novelty (the paper: this batch, its mean), so that walked-like
    #   ground is not a negative in half the batches.
    mission: {<<: *release_mission, reprojection_range: 12.0}
    learning:
      <<: *release_learning
      threshold_window: 20
      novelty: nearest
      memory_size: 4096
      memory_gap: 2.0
      confidence_window: 20
      confidence_quantile: 0.9

  paper-stego:
    <<: *release
    description: STEGO codes (DINO ViT-B/8 + STEGO head; E is the checkpoint's code size), STEGO + k-means segments (k=20), pixel inference; the authors' release default
    # the published STEGO checkpoints (and the WVN authors' fine-tuned one) sit on ViT-B/8
    backbone: {name: stego, params: {model: vit_base_patch8_224.dino, weights: hub}}
    subsampler: {name: stego_knn, params: {k: 20}}
    inference: {name: pixel}

  paper-slic:
    <<: *release
    description: DINO ViT-S/16 features, SLIC segments, segment inference; the earlier WVN setup (RSS 2023)
    backbone: {name: dino, params: {model: vit_small_patch16_224.dino, weights: hub}}
    subsampler: {name: slic, params: {n_segments: 100, compactness: 10.0}}
    inference: {name: segment}

  dino-random:
    <<: *release
    description: DINO ViT-S/8 features, 100 random pixels, pixel inference (the paper's sub-sampling ablation)
    backbone: {name: dino, params: {model: vit_small_patch8_224.dino, weights: hub}}
    subsampler: {name: random, params: {n: 100}}
    inference: {name: pixel}
