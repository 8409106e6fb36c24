# Where every value of a preset comes from: `wvn config show --origin PRESET` prints it.
#
#   paper:    Mattamala, Frey et al., "Wild Visual Navigation" (/work/shared/paper), by section
#   release:  the authors' code, leggedrobotics/wild_visual_navigation at 8b9caf9 (and, for
#             STEGO, leggedrobotics/self_supervised_segmentation), by file and name
#   project:  chosen here, with the measurement or the reason (docs/parity.md has them all)
#
# Lookup for a value KEY of preset P: presets.P, then (for a plugin's params) plugins under
# PLUGIN.PARAM, then defaults. A key names that value or, as a prefix, every value under it.
# In presets.release every entry is [value, source]: tests/config/test_origins.py pins the
# release preset to these values, so neither changes without the other.

defaults:
  description: "project: the preset's one-line summary"
  image_size: "paper Sec. 3.2.2 (224 x 224); release default.yaml network_input_image_height/width"
  image_resize: "project: squash, the paper's 'resize to 224 x 224' taken literally (release: crop, image_projector.py)"
  score.name: "paper Sec. 3.3.1 (traction, Eq. 1-2); release wvn_learning_node.py update_velocity_tracking"
  supervision.mode: "release: graphs.py DistanceWindowGraph (the paper's ring buffer of N_sup nodes is mode: ring)"
  supervision.d_sup: "release: default.yaml supervision_graph_dist_thr (paper Sec. 3.4.1 names d_sup, gives no value)"
  supervision.max_distance: "release: default.yaml traversability_radius"
  supervision.n_sup: "project: mode ring only (paper Sec. 3.4.1 gives no N_sup); unused in mode distance"
  supervision.window: "project: along the track, so a loop cannot keep old track (release: straight, graphs.py)"
  supervision.footprint_tau: "project: the lower of the two nodes, a patch is as good as its worst end (release: newer)"
  mission.d_mis: "release: default.yaml image_graph_dist_thr (paper Sec. 3.4.2 names d_mis, gives no value)"
  mission.image_max_age: "release: traversability_estimator.py add_supervision_node frees a node's debug data after 30 s"
  mission.reprojection_range: "release: traversability_estimator.py, nodes within the supervision graph's max_distance (default.yaml traversability_radius)"
  mission.spacing: "project: per camera, so cameras mounted apart do not take each other's nodes (release: base, graphs.py)"
  mission.reprojection_from: "project: straight line from the footprint, any camera that may see it (release: newest_node)"
  learning.hidden: "paper Sec. 3.5; release experiment_params.py SimpleMlpCfgParams.hidden_sizes [256, 32, 1]"
  learning.lr: "paper Sec. 3.5.3 (0.001); release experiment_params.py OptimizerParams.lr"
  learning.weight_decay: "paper Sec. 3.5.3 (Adam, no weight decay); release traversability_estimator.py, torch.optim.Adam without weight_decay"
  learning.w_trav: "paper Sec. 3.5.3; release experiment_params.py LossParams.w_trav"
  learning.w_reco: "paper Sec. 3.5.3; release experiment_params.py LossParams.w_reco"
  learning.batch_nodes: "paper Sec. 3.5.3 (8 valid mission nodes); release experiment_params.py AblationDataModuleParams.batch_size"
  learning.min_valid_nodes: "release: default.yaml min_samples_for_training (training needs more valid nodes than this)"
  learning.confidence: "paper Sec. 3.5.1 (Gaussian; release: linear, confidence_generator.py)"
  learning.k_sigma: "paper Sec. 3.5.3 (k_sigma = 2; release: default.yaml confidence_std_factor 1.0)"
  learning.untraversed: "paper Sec. 3.5.2 (untraversed segments weighted by 1 - c, each pushed towards 0)"
  learning.threshold_rule: "paper Sec. 3.5.3 (the threshold from the ROC at a maximum FPR)"
  learning.target_fpr: "paper Sec. 3.5.3 (maximum FPR 0.15; the deployed release publishes no threshold)"
  learning.threshold_window: "project: 1 batch, the SPEC's per-batch ROC (paper Sec. 3.5.2: computed throughout training)"
  learning.threshold_tau: "paper Sec. 3.5.3 (the ROC's positives: every traversed segment)"
  learning.novelty: "paper Sec. 3.5.1 (the auto-encoder's reconstruction loss); release confidence_generator.py fed the reconstruction loss"
  learning.memory_size: "project: novelty 'nearest' only (docs/learning.md); unused with reconstruction"
  learning.memory_gap: "project: novelty 'nearest' only (docs/learning.md); unused with reconstruction"
  learning.memory_keep: "project: novelty 'nearest' only, a uniform sample (docs/learning.md); unused with reconstruction"
  learning.memory_replay: "project: novelty 'nearest' only, none: the batch's own segments alone, as the paper trains (docs/learning.md); unused with reconstruction"
  learning.novelty_centre: "project: novelty 'nearest' only, none: segments compared as they are, as the paper's novelty reads them (docs/learning.md); unused with reconstruction"
  learning.scale_by_confidence: "paper Sec. 3.5 (the network's traversability is what is published; the confidence beside it)"
  learning.confidence_window: "paper Sec. 3.5.1 (mu, sigma of the current batch); release confidence_generator.py latest_measurement"
  learning.confidence_quantile: "paper Sec. 3.5.1 (c = 1 up to the mean); release confidence_generator.py latest_measurement"
  learning.reduction: "paper Sec. 3.5.2 (sums of squared errors; release: means, loss.py anomaly_balanced)"
  learning.train_rate: "release: default.yaml learning_thread_rate (10 Hz)"
  learning.seed: "project: the seed of every random choice here"
  runtime.weight_sync_period: "paper Sec. 5.1 (weights shared every 5 s; release: 1 s, default.yaml load_save_checkpoint_rate)"
  runtime.max_frame_rate: "project: every frame of a replay (release: default.yaml image_callback_rate 10 Hz)"
  runtime.infer_every: "project: 1, every frame is inferred (release: wvn_feature_extractor_node.py infers every image it takes)"
  runtime: "project: how the pipeline runs; changes neither the method nor, in replay, its result"
  mapper.name: "project: a robot-centric 12 x 12 m grid of 0.1 m cells, the local map the issue asks for (docs/navigation.md); the release feeds elevation_mapping_cupy instead"
  planner.name: "project: A* on the grid map (docs/navigation.md); the release hands planning to field_local_planner"
  follower.name: "project: pure pursuit of a carrot (docs/navigation.md); the release's smart_carrot configs do the same outside this code"
  navigation: "project: the closed loop's rates and limits (docs/navigation.md); camera frames at 10 Hz as the release's image_callback_rate"

plugins:
  traction.k: "release: wvn_learning_node.py SupervisionGenerator(sigmoid_slope=20) (paper Eq. 2 gives no value)"
  traction.v_thr: "release: wvn_learning_node.py SupervisionGenerator(sigmoid_cutoff=0.25)"
  traction.max_velocity: "release: supervision_generator.py update_velocity_tracking(max_velocity=1.0)"
  traction.process_noise: "release: wvn_learning_node.py SupervisionGenerator(kf_process_cov=0.1)"
  traction.measurement_noise: "release: wvn_learning_node.py SupervisionGenerator(kf_meas_cov=10)"
  traction.x0: "release: supervision_generator.py initial state 0"
  traction.p0: "release: supervision_generator.py initial covariance 0.1"
  traction.huber_delta: "release: wvn_learning_node.py SupervisionGenerator(kf_outlier_rejection_delta=0.5)"
  traction.tau_min: "release: supervision_generator.py torch.clamp(min=0.001)"
  traction.tau_max: "release: supervision_generator.py torch.clamp(max=1.0)"
  traction.pairing: "release: wvn_learning_node.py ApproximateTimeSynchronizer pairs state and command nearest in time"
  traction.max_pair_gap: "release: wvn_learning_node.py ApproximateTimeSynchronizer(slop=0.5)"
  traction.filter: "project: time-aware, the same smoothing at any sensor rate (docs/supervision.md; release: per_sample)"
  traction.reference_period: "project: 0.1 s, the release's 10 Hz supervision callback; time-aware filter only"
  traction.rate: "project: every sample, the time-aware filter needs no thinning (release: 10, default.yaml supervision_callback_rate)"
  slic.n_segments: "paper Sec. 3.2.3 (~100 segments); release default.yaml slic_num_components 100"
  slic.compactness: "release: feature_extractor.py slic_compactness 10"
  slic.iterations: "project: scikit-image's default (the release runs fast_slic)"
  slic.downscale: "project: half resolution, 3x faster and as pure (docs/features.md, 'Subsamplers')"
  stego_knn.k: "release: feature_extractor.py n_image_clusters 20 (paper Sec. 3.2.3: a fixed number per image)"
  stego_knn.input: "release: stego_interface.py clusters the STEGO codes"
  stego_knn.iterations: "project: 20, with the stop when no assignment changes (release: 100, STEGO KMeans max_iterations)"
  stego_knn.init: "project: seeded k-means++ on each image (release: first_image, STEGO KMeans)"
  stego_knn.centres: "project: spherical k-means, the centre of unit vectors (release: mean, STEGO KMeans)"
  stego_knn.tolerance: "project: stop when no assignment changes (release: 0.001, STEGO KMeans)"
  random.n: "paper Sec. 3.2.3 (100 embeddings); release wvn_feature_extractor_node.py n_random_pixels=100"
  dino.model: "paper Sec. 3.2.2 (DINO-ViT); release default.yaml dino_backbone vit_small, dino_patch_size 8"
  dino.weights: "project: timm's copy of the official DINO weights from the hub (release: the same DINO weights)"
  stego.model: "release: stego_interface.py model_path, a ViT-B/8 STEGO checkpoint"
  stego.weights: "project: hub downloads STEGO's cocostuff27_vit_base_5.ckpt; the release runs the WVN authors' fine-tuned stego_cocostuff27_vit_base_5_cluster_linear_fine_tuning.ckpt (point weights at it)"
  stego.dim: "release: feature_extractor.py feature_dim 90 (a checkpoint brings its own)"
  stego.output: "release: feature_extractor.py compute_stego returns the STEGO codes"
  multiscale: "project: the weight-free backbone (docs/features.md, 'multiscale and obstacles', benchmarks/quality.py)"
  segment.method: "project"
  pixel.method: "project: fast, equal to naive to 1e-5 and over 10x faster (docs/features.md)"
  local_grid: "project: docs/navigation.md (0.1 m cells and a 12 x 12 m window as issue 17 asks; every 4th pixel, 8 m range and 30 s decay chosen, not tuned)"
  global_grid: "project: docs/navigation.md (the local_grid's fusion on one fixed 100 x 100 m grid, no decay)"
  astar: "project: docs/navigation.md (0.2 m planning cells: a plan in 8 ms mean on the 12 m window, one core, docs/navigation.md; inflation 0.5 m: the 0.8 x 0.4 m footprint turns within 0.45 m)"
  dwa: "project: docs/navigation.md (5 x 15 commands over 2.5 s: the 1 m/s, 1 rad/s limits of pure_pursuit; the 0.8 x 0.4 m footprint of the simulated robot; astar's cost and guide path)"
  pure_pursuit: "project: docs/navigation.md (1 m carrot and 1 m/s, the demonstration's lookahead and speed in the simulator)"

presets:
  offline:
    backbone.name: "project: no download needed (docs/features.md)"
    subsampler.name: "paper Sec. 3.2.3 (SLIC)"
    subsampler.params.n_segments: "project: 100 asked (about 70 made on the shipped images, docs/features.md); README 'Quality' was measured with it"
    inference.name: "project: segment inference with SLIC segments (docs/features.md, multiscale)"
    mission.reprojection_range: "project: 12 m, benchmarks/quality.py (README 'Quality': 3 m gave AUROC 0.946 / 0.938 at 60 s, 12 m 0.986 / 0.985)"
    learning.untraversed: "project: propagate, dev worlds park and meadow, with weight_decay and threshold_rule (docs/learning.md 'Both together' and 'A cut the scores make': AUROC and accuracy above the earlier preset's on both dev worlds after 60 and 240 s)"
    learning.weight_decay: "project: 2, dev worlds park and meadow, with untraversed propagate (docs/learning.md 'Weight decay' and 'Both together')"
    learning.threshold_rule: "project: otsu, dev worlds park and meadow, with the two above; post hoc on the kept dev runs, then the benchmark (docs/learning.md 'A cut the scores make')"
    learning.threshold_window: "project: 20 batches, benchmarks/quality.py (README 'Quality': one batch moved the threshold by 0.147 a step)"
    learning.novelty: "project: nearest walked segment, chosen on the dev worlds park and meadow (docs/learning.md: a rarely walked terrain was pulled to 0)"
    learning.memory_size: "project: 4096 walked segments, dev worlds (docs/learning.md; 1024: -0.005 AUROC, 4x cheaper)"
    learning.memory_gap: "project: 2 s, dev worlds (docs/learning.md; without it 0.865 instead of 0.967, park 240 s)"
    learning.memory_keep: "project: coverage, dev worlds (docs/learning.md; park 600 s seed 0: 0.842 instead of 0.532 with a uniform sample, seed 1: 0.404 instead of 0.473)"
    learning.memory_replay: "project: 128 remembered walked segments a batch, about two thirds of its own walked ones (~190); the one value tried before adopting it, on the dev worlds; 64 and 256, tried later on the 240 s drives: 64 the same, 256 lower on park (docs/learning.md; park 600 s seeds 0 / 1: 0.899 / 0.943 instead of 0.842 / 0.404)"
    learning.confidence_window: "project: 20 batches, dev worlds (docs/learning.md; 1 batch: 0.506 instead of 0.967, park 240 s)"
    learning.confidence_quantile: "project: 0.9, dev worlds (docs/learning.md; the mean: 0.511 instead of 0.967, park 240 s)"
  paper-stego:
    backbone.name: "paper Sec. 3.2.2-3.2.3 (STEGO features and segments)"
    subsampler.name: "paper Sec. 3.2.3 (STEGO + k-means per image)"
    inference.name: "paper Sec. 3.2.4 and 5.2.1 (pixel-wise)"
    image_resize: "release: image_projector.py and dino_interface.py resize the shortest side to 224 and centre-crop"
    supervision.window: "release: graphs.py DistanceWindowGraph drops the oldest nodes farther than max_distance in a straight line"
    supervision.footprint_tau: "release: traversability_estimator.py add_supervision_node paints the footprint with the new node's traversability"
    mission.spacing: "release: graphs.py BaseGraph, one graph; nodes.py distance_to on the base pose"
    mission.reprojection_from: "release: traversability_estimator.py get_nodes_within_radius_range from the last mission node, graphs.py dijkstra"
    subsampler.params.iterations: "release: stego.py KMeans(max_iterations=100)"
    subsampler.params.init: "release: modules.py KMeans keeps its first random start for every image"
    subsampler.params.centres: "release: modules.py KMeans, centres are means of the raw codes"
    subsampler.params.tolerance: "release: modules.py KMeans(tolerance=10e-4)"
  paper-slic:
    backbone.name: "paper Sec. 3.2.2 (DINO-ViT); the earlier WVN (RSS 2023)"
    backbone.params.model: "project: ViT-S/16 of the earlier WVN (RSS 2023) (release: ViT-S/8, default.yaml)"
    subsampler.name: "paper Sec. 3.2.3 (SLIC)"
    subsampler.params.n_segments: "project: 150 asked gives the paper's ~100 (100.2 on the six shipped images, docs/features.md); release default.yaml slic_num_components 100 with fast_slic"
    inference.name: "paper Sec. 5.2.1 (segment-wise)"
    image_resize: "release: image_projector.py and dino_interface.py resize the shortest side to 224 and centre-crop"
    supervision.window: "release: graphs.py DistanceWindowGraph drops the oldest nodes farther than max_distance in a straight line"
    supervision.footprint_tau: "release: traversability_estimator.py add_supervision_node paints the footprint with the new node's traversability"
    mission.spacing: "release: graphs.py BaseGraph, one graph; nodes.py distance_to on the base pose"
    mission.reprojection_from: "release: traversability_estimator.py get_nodes_within_radius_range from the last mission node, graphs.py dijkstra"
  dino-random:
    backbone.name: "paper Sec. 3.2.2 (DINO-ViT); release default.yaml feature_type options"
    subsampler.name: "paper Sec. 3.2.3 and 5.2.2 (random sub-sampling)"
    inference.name: "paper Sec. 5.2.2 (pixel-wise)"
    image_resize: "release: image_projector.py and dino_interface.py resize the shortest side to 224 and centre-crop"
    supervision.window: "release: graphs.py DistanceWindowGraph drops the oldest nodes farther than max_distance in a straight line"
    supervision.footprint_tau: "release: traversability_estimator.py add_supervision_node paints the footprint with the new node's traversability"
    mission.spacing: "release: graphs.py BaseGraph, one graph; nodes.py distance_to on the base pose"
    mission.reprojection_from: "release: traversability_estimator.py get_nodes_within_radius_range from the last mission node, graphs.py dijkstra"
  release:
    description: "project: the preset's one-line summary"
    backbone.name: [stego, "release: default.yaml feature_type"]
    backbone.params.model: [vit_base_patch8_224.dino, "release: stego_interface.py model_path, stego_cocostuff27_vit_base_5_cluster_linear_fine_tuning.ckpt (ViT-B/8)"]
    backbone.params.weights: [hub, "project: STEGO's cocostuff27_vit_base_5.ckpt; the release's fine-tuned checkpoint (stego_interface.py model_path) is not on a hub: point weights at it"]
    backbone.params.dim: [90, "release: feature_extractor.py feature_dim (a checkpoint brings its own)"]
    backbone.params.output: [codes, "release: feature_extractor.py compute_stego"]
    subsampler.name: [stego_knn, "release: default.yaml segmentation_type stego, stego_interface.py run_clustering"]
    subsampler.params.k: [20, "release: feature_extractor.py n_image_clusters"]
    subsampler.params.iterations: [100, "release: stego.py KMeans(max_iterations=100)"]
    subsampler.params.input: [auto, "release: stego_interface.py clusters the codes"]
    subsampler.params.init: [first_image, "release: modules.py KMeans keeps its first random start for every image"]
    subsampler.params.centres: [mean, "release: modules.py KMeans, means of the raw codes"]
    subsampler.params.tolerance: [0.001, "release: modules.py KMeans(tolerance=10e-4)"]
    score.name: [traction, "release: wvn_learning_node.py update_velocity_tracking"]
    score.params.k: [20.0, "release: wvn_learning_node.py SupervisionGenerator(sigmoid_slope=20)"]
    score.params.v_thr: [0.25, "release: wvn_learning_node.py SupervisionGenerator(sigmoid_cutoff=0.25)"]
    score.params.max_velocity: [1.0, "release: supervision_generator.py update_velocity_tracking(max_velocity=1.0)"]
    score.params.process_noise: [0.1, "release: wvn_learning_node.py SupervisionGenerator(kf_process_cov=0.1)"]
    score.params.measurement_noise: [10.0, "release: wvn_learning_node.py SupervisionGenerator(kf_meas_cov=10)"]
    score.params.x0: [0.0, "release: supervision_generator.py initial state"]
    score.params.p0: [0.1, "release: supervision_generator.py initial covariance"]
    score.params.huber_delta: [0.5, "release: wvn_learning_node.py SupervisionGenerator(kf_outlier_rejection_delta=0.5)"]
    score.params.tau_min: [0.001, "release: supervision_generator.py torch.clamp(min=0.001)"]
    score.params.tau_max: [1.0, "release: supervision_generator.py torch.clamp(max=1.0)"]
    score.params.pairing: [nearest, "release: wvn_learning_node.py ApproximateTimeSynchronizer"]
    score.params.max_pair_gap: [0.5, "release: wvn_learning_node.py ApproximateTimeSynchronizer(slop=0.5)"]
    score.params.filter: [per_sample, "release: kalman_filter.py, one step per robot state taken"]
    score.params.reference_period: [0.1, "project: unused with filter: per_sample"]
    score.params.rate: [10.0, "release: default.yaml supervision_callback_rate, wvn_learning_node.py robot_state_callback"]
    inference.name: [pixel, "release: default.yaml prediction_per_pixel"]
    inference.params.method: [fast, "project: equal to naive to 1e-5 (the release runs the network on every pixel)"]
    image_size: [[224, 224], "release: default.yaml network_input_image_height/width"]
    image_resize: [crop, "release: image_projector.py, dino_interface.py, stego_interface.py: Resize(224) + CenterCrop(224)"]
    supervision.mode: [distance, "release: traversability_estimator.py DistanceWindowGraph"]
    supervision.d_sup: [0.1, "release: default.yaml supervision_graph_dist_thr"]
    supervision.max_distance: [3.0, "release: default.yaml traversability_radius"]
    supervision.n_sup: [30, "project: unused in mode distance"]
    supervision.window: [straight, "release: graphs.py DistanceWindowGraph.add_node"]
    supervision.footprint_tau: [newer, "release: traversability_estimator.py add_supervision_node, mask * pnode.traversability"]
    mission.d_mis: [0.2, "release: default.yaml image_graph_dist_thr"]
    mission.image_max_age: [30.0, "release: traversability_estimator.py add_supervision_node, clear_debug_data after 30 s"]
    mission.reprojection_range: [3.0, "release: traversability_estimator.py, the supervision graph's max_distance (default.yaml traversability_radius)"]
    mission.spacing: [base, "release: graphs.py BaseGraph.add_node, nodes.py distance_to on pose_base_in_world"]
    mission.reprojection_from: [newest_node, "release: traversability_estimator.py get_nodes_within_radius_range, graphs.py dijkstra"]
    learning.hidden: [[256, 32], "release: experiment_params.py SimpleMlpCfgParams.hidden_sizes"]
    learning.lr: [0.001, "release: experiment_params.py OptimizerParams.lr"]
    learning.weight_decay: [0.0, "release: traversability_estimator.py, torch.optim.Adam without weight_decay"]
    learning.w_trav: [0.03, "release: experiment_params.py LossParams.w_trav"]
    learning.w_reco: [0.5, "release: experiment_params.py LossParams.w_reco"]
    learning.batch_nodes: [8, "release: experiment_params.py AblationDataModuleParams.batch_size, traversability_estimator.py make_batch"]
    learning.min_valid_nodes: [5, "release: default.yaml min_samples_for_training"]
    learning.confidence: [linear, "release: experiment_params.py LossParams.method latest_measurement, confidence_generator.py"]
    learning.k_sigma: [1.0, "release: default.yaml confidence_std_factor"]
    learning.untraversed: [weighted, "release: loss.py, untraversed segments weighted by 1 - confidence"]
    learning.threshold_rule: [roc, "project: the paper's ROC (Sec. 3.5.3); the deployed release computes no threshold"]
    learning.target_fpr: [0.15, "paper Sec. 3.5.3: the deployed release publishes the raw traversability, no threshold"]
    learning.threshold_window: [1, "project: the SPEC's per-batch ROC; the deployed release computes no threshold"]
    learning.threshold_tau: [null, "project: the paper's ROC (Sec. 3.5.3, every traversed segment a positive); the deployed release computes no threshold"]
    learning.novelty: [reconstruction, "release: traversability_estimator.py, the confidence of the reconstruction loss (confidence_generator.py)"]
    learning.memory_size: [4096, "project: novelty 'nearest' only; unused with reconstruction, as in the release"]
    learning.memory_gap: [2.0, "project: novelty 'nearest' only; unused with reconstruction, as in the release"]
    learning.memory_keep: [uniform, "project: novelty 'nearest' only; unused with reconstruction, as in the release"]
    learning.memory_replay: [0, "project: novelty 'nearest' only; unused with reconstruction, as in the release"]
    learning.novelty_centre: [none, "project: novelty 'nearest' only; unused with reconstruction, as in the release"]
    learning.scale_by_confidence: [false, "release: wvn_feature_extractor_node.py publishes the network's traversability and the confidence as two images"]
    learning.confidence_window: [1, "release: confidence_generator.py latest_measurement (this batch's losses)"]
    learning.confidence_quantile: [null, "release: confidence_generator.py latest_measurement (the mean of this batch's losses)"]
    learning.reduction: [mean, "release: experiment_params.py LossParams.anomaly_balanced, loss.py"]
    learning.train_rate: [10.0, "release: default.yaml learning_thread_rate"]
    learning.seed: [42, "release: traversability_estimator.py seed_everything(42) (the random streams differ)"]
    runtime.device: [auto, "release: default.yaml device cuda; auto takes CUDA where there is one"]
    runtime.threads: [null, "project: torch's default"]
    runtime.infer_every: [1, "release: wvn_feature_extractor_node.py infers every image it takes"]
    runtime.max_frame_rate: [10.0, "release: default.yaml image_callback_rate"]
    runtime.weight_sync_period: [1.0, "release: default.yaml load_save_checkpoint_rate (1 Hz)"]
    runtime.checkpoint_period: [60.0, "project: crash safety"]
    runtime.on_plugin_error: [skip, "project: the release raises from the failed callback"]
    runtime.overlays: [6, "project: pictures written"]
    runtime.eval_period: [1.0, "project: evaluation against labels"]
    mapper.name: [local_grid, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.resolution: [0.1, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.stride: [4, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.max_range: [8.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.min_weight: [0.05, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.full_weight: [2.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.size: [12.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    mapper.params.decay: [30.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.name: [astar, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.resolution: [0.2, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.trav_weight: [10.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.unknown_cost: [1.5, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.lethal: [0.05, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.inflation: [0.5, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.inflated_cost: [50.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    planner.params.max_expansions: [200000, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.name: [pure_pursuit, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.params.lookahead: [1.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.params.max_speed: [1.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.params.max_turn_rate: [1.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.params.slow_speed: [0.3, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    follower.params.turn_in_place: [60.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    navigation.frame_rate: [10.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    navigation.replan_rate: [2.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    navigation.goal_tolerance: [0.5, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    navigation.give_up_after: [3.0, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    navigation.learn_online: [false, "project: the release hands navigation to other packages (elevation_mapping_cupy, field_local_planner); this project's default (docs/navigation.md)"]
    runtime.backbone_batch: [1, "project: one frame at a time, as the release's feature node takes them"]
