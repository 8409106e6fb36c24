# Named pipelines (presets). A config selects one with `extends: NAME` and overrides
# any key. Each preset names one plugin per slot with its params, plus the run
# parameters of SPEC sections 2-4, shared below: the paper's values where it gives them
# (Gaussian confidence, k_sigma 2, summed losses, weights handed over every 5 s, FPR
# 0.15), the authors' release's where it does not (d_sup, the 3 m window, d_mis, ...).
# The `release` preset is the authors' deployed configuration throughout.
# `wvn presets` lists them; `wvn config show NAME` prints one fully resolved, and
# `wvn config show --origin NAME` where each value comes from (origins.yaml).
# docs/parity.md: every difference from the paper and the release, and its setting.

shared: &release                     # (anchor names kept from 0.1)
  score: {name: traction}            # SPEC section 2; constants: `wvn plugins`
  image_size: [224, 224]
  supervision: &release_supervision  # SPEC section 3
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

paper: &paper
  <<: *release
  image_resize: crop
  supervision: {<<: *release_supervision, window: straight, footprint_tau: newer}
  mission: {<<: *release_mission, spacing: base, reprojection_from: newest_node}

presets:
  offline:
    <<: *release
    description: weight-free colour + texture features, SLIC segments, segment inference; needs no download (the embedded default)
    # chroma 'ratio': colour that a brighter or darker light leaves alone (wvn_builtins/backbones/multiscale.py)
    backbone: {name: multiscale, params: {chroma: ratio}}
    subsampler: {name: slic, params: {n_segments: 100, compactness: 10.0}}
    inference: {name: segment}
    # Departures from the shared values above, chosen on the dev worlds park and meadow only
    # (benchmarks/quality.py; docs/learning.md has the mechanism and the ablation):
    # - footprints label ground up to 12 m ahead instead of 3 m, so far ground is learned
    #   rather than flagged as unknown;
    # - the threshold's ROC pools the latest 20 batches (2 s of training), since one batch
    #   of 8 nodes moves it by ~0.15 from step to step;
    # - confidence from the distance to the nearest walked segment (a memory of 4096), not
    #   the reconstruction error: a terrain walked rarely but seen often unwalked keeps a
    #   low error, so its unwalked segments counted as sure negatives and pulled it to 0;
    #   once full, the memory drops its most redundant segment rather than a random one, so
    #   that in a long drive a terrain walked 1 % of the time keeps its memories; and 128
    #   of those memories join every batch as walked segments, so that such a terrain is
    #   trained on as often as the memory holds it, not in one batch of a dozen;
    # - confidence fitted over 20 batches and held at 1 up to the 0.9 quantile of the
    #   walked segments' novelty (the paper: this batch, its mean), so that walked-like
    #   ground is not a negative in half the batches;
    # - an untraversed segment is pulled towards the tau of its nearest walked memory as far
    #   as it looks walked (c (f - tau_nn)^2 + (1 - c) f^2), not only pushed down, so that
    #   familiar ground the robot did not step on scores as what walking its look taught;
    # - decoupled weight decay (AdamW, 2), so that a push the batches no longer give fades
    #   instead of holding a look at 0 for the rest of the drive;
    # - the threshold is Otsu's cut of the pooled scores, not the ROC's at 15 % FPR: with
    #   the pull, many of the ROC's negatives are walkable and score high, and its cut
    #   climbed into the grass; the loss's own two targets (0 and tau) part the scores.
    mission: {<<: *release_mission, reprojection_range: 12.0}
    learning:
      <<: *release_learning
      untraversed: propagate
      weight_decay: 2.0
      threshold_rule: otsu
      threshold_window: 20
      novelty: nearest
      memory_size: 4096
      memory_gap: 2.0
      memory_keep: coverage
      memory_replay: 128
      confidence_window: 20
      confidence_quantile: 0.9

  # The paper presets: the paper's values, and where it is silent the release's way
  # (centre crop, the straight 3 m window, the newer node's tau, one mission graph spaced
  # by the base, reprojection along the graph from the newest node, STEGO's k-means).
  paper-stego:
    <<: *paper
    description: STEGO codes (DINO ViT-B/8 + STEGO head; E is the checkpoint's code size), STEGO + k-means segments (k=20), pixel inference; the paper's STEGO setup
    # the published STEGO checkpoints (and the WVN authors' fine-tuned one) sit on ViT-B/8
    backbone: {name: stego, params: {model: vit_base_patch8_224.dino, weights: hub}}
    subsampler: {name: stego_knn, params: {k: 20, init: first_image, centres: mean, tolerance: 0.001, iterations: 100}}
    inference: {name: pixel}

  paper-slic:
    <<: *paper
    description: DINO ViT-S/16 features, SLIC segments, segment inference; the earlier WVN setup (RSS 2023)
    backbone: {name: dino, params: {model: vit_small_patch16_224.dino, weights: hub}}
    # 150 asked gives the paper's ~100 on the shipped real images (docs/features.md, "Subsamplers")
    subsampler: {name: slic, params: {n_segments: 150, compactness: 10.0}}
    inference: {name: segment}

  dino-random:
    <<: *paper
    description: DINO ViT-S/8 features, 100 random pixels, pixel inference (the paper's sub-sampling ablation)
    backbone: {name: dino, params: {model: vit_small_patch8_224.dino, weights: hub}}
    subsampler: {name: random, params: {n: 100}}
    inference: {name: pixel}

  # The authors' deployed configuration (leggedrobotics/wild_visual_navigation 8b9caf9:
  # wild_visual_navigation_ros/config/wild_visual_navigation/default.yaml and the code
  # defaults the two ROS nodes run with); origins.yaml gives each value's file.
  release:
    <<: *paper
    description: the authors' deployed release (STEGO ViT-B/8, k-means k=20, pixel inference, 10 Hz scoring, linear confidence, mean losses, 1 s hand-over)
    backbone: {name: stego, params: {model: vit_base_patch8_224.dino, weights: hub}}
    subsampler: {name: stego_knn, params: {k: 20, init: first_image, centres: mean, tolerance: 0.001, iterations: 100}}
    inference: {name: pixel}
    score: {name: traction, params: {filter: per_sample, pairing: nearest, rate: 10.0}}
    learning: {<<: *release_learning, confidence: linear, k_sigma: 1.0, reduction: mean, seed: 42}
    runtime: {weight_sync_period: 1.0, max_frame_rate: 10.0}
