# Latent-SVM training of the mixture of parts (dpm4d_torch.training.run; fmp-reference "Training").
seed: 0
device: cpu            # cpu | cuda | auto (cuda when available)
dtype: float32         # float32 (fast) | float64
resume: true           # continue from OUT/train_state.pt when it is there
init_from: null        # a pose-release *_model.mat to start from (RGB fine-tuning; types latent)
init_rgb_from: null    # a pose-release *_model.mat whose part templates start the RGB templates of the parts at the
                       # same joints (real appearance for an RGB-D model; its depth templates come from stage 1)
num_frames: null       # train on at most this many frames (evenly spaced); null: all of them
segmented_background: 0.0  # mm given to the pixels MSER segmentation (segmentation.train) removes; 0: no reading
                       # (holes, whose borders vote no depth gradient), as eval's pipeline does
rounds: 6              # stage-2 rounds (relabel positives, mine negatives, SGD, shrink cache); the wrong-pose
                       # constraints need them: 4 rounds left seeds 0-3 at PCK@0.2 92.6 mean, 6 at 96.2 (docs/training.md)
radius: 8              # distance-transform window (exact either way)
compile: null          # true: fuse inference's message-passing loops with torch.compile (same model;
                       # ~10-35 s of compiling per process); null: the DPM4D_COMPILE environment variable
thresh_percentile: 5   # model.thresh = this percentile of the positives' scores
thresh_at_most_published: true  # with init_from, model.thresh is at most the published model's own: a fine-tuned
                       # model's percentile lies above what it scores another domain's people (domain B: no pose
                       # found at 1.00; 94.3 PCK@0.2 at PARSE's -0.76; docs/results/crossdomain.md)
centre_offsets: true   # after the last round, measure on the training frames how far each part's box centre lies
                       # from its label (per part and type, dpm4d_torch.training.centre_offsets) and report part
                       # points moved by it; false: the box centres (the reference)
part_size: true        # RGB-D models: measure on the training labels the band of a person's part box side in mm
                       # (dpm4d_torch.training.part_size, widened by one pyramid level) and keep at detection only
                       # poses of that size at the depth under their parts (eval.part_size); false: no band (the reference)
progress: true         # tqdm bars
verbose: true          # progress messages at INFO (console, OUT/train.log); false: at DEBUG (hydra.verbose=dpm4d_torch shows them)
pictures: true         # templates.png (Fig. 1a), tree_type<k>.png (Fig. 1b)
distributed:
  backend: null        # null: gloo on CPU, nccl on CUDA (only under torchrun)

positives:
  box_fraction: 0.2    # part box side = fraction x the larger side of the joint box
  crop_boxes: 7        # side of the warped positive crop, in part boxes
  label_scale: 1.0     # the part box becomes label_scale * sbin * filter_size pixels in the crop
  flip: true           # left/right mirrors (skeleton flip permutation)
  keep_truncated: true # labelled joints beyond the frame (a truncated person) place their parts in the crop's
                       # padding, as the reference's labels do; false: they are treated as missing
  size_from: auto      # the joints whose box sizes the part boxes: visible (those in the image), placed (every
                       # joint that places a part: with keep_truncated also those beyond the frame, so a truncated
                       # person's parts have a whole person's size, as in the size band), or auto: placed where every
                       # training set has person-free frames of its own (the generated sets), else visible (a user's
                       # set such as CAD-60, alone or mixed). placed, trained on A: A held-out 86.2 -> 87.7, B held-out
                       # 78.3 -> 81.8 PCK@0.2 (seeds 0-4); trained on B (no person-free frames) it collapsed a seed:
                       # B's test subject 91.7 -> 49.3 (docs/results/crossdomain.md)
  beyond_frame: zeros  # what a truncated person's crop holds beyond the frame: zeros (black, no depth: the frame's
                       # edge is an edge in the crop), or padding (the colour repeated, and the feature cells beyond
                       # the frame set to the pyramid's padding, 0 with the truncation channels 1, as a test image's
                       # parts beyond its frame see them); a fixed HOG backbone only. With size_from=placed, padding
                       # ended the B-trained seed-1 collapse (49.3 -> 93.7) but stayed below visible on the held-out
                       # sets; with visible it lost there for A- and B-trained seeds 0, 1 (docs/results/crossdomain.md);
                       # blank: the colour repeated, those cells 0 (the truncation channels too): no appearance there;
                       # with placed, B-trained seeds 0 / 1 still fell to 68.3 / 61.1 on B held-out (visible: 75.8-78.3)
  angles: [-7.5, 7.5]  # rotations (degrees) besides 0 (the reference also uses +-15)
  occluders:           # copies of positives with a box in front of the lower body (training.positives.occlude_lower_body):
    copies: 0.3        #   fraction of the positives copied so (0: off, the reference; train=reference)
    top: [0.5, 0.8]    #   the box's top, as a fraction of the parts' vertical extent below the highest
    margin: [0.05, 0.4]  # its sides beyond the parts below its top, x that extent
  iou: 0.3             # latent positives: every part's box overlaps its label by more than this
  batch: 16            # crops per pyramid when relabelling
  cache_pyramids: true # keep the positives' pyramids (only the levels an IoU > iou allows)

clusters:
  restarts: 100        # k-means restarts (keep the lowest total distance)
  iters: 100
  min_size: 3          # clusters with fewer members are dropped (v1.4)

negatives:
  max_frames: null     # person-free frames used (ROOT/negatives), null: all
  segmented: true      # segmentation.train applies to the negatives too; false: their raw depth (walls, furniture)
  from_positive_frames: all  # background strips of this many positive frames (an int, or all)
  positive_frames: strips    # strips: those strips (min_size, margin_fraction away from the person); frames: the whole
                             # frames, mined only for configurations off the person's box grown by margin_fraction
  generated_rooms: auto      # person-free rooms of the synthetic generator added to the negatives: an int, or auto
                             # (40 where the data have no person-free frames, as real CAD-60; else none)
  photos: null               # a folder of real person-free photos (jpg/png) added as negatives, RGB models only (the
                             # reference's 1,218 INRIA photos; e.g. the sample images python packages ship:
                             # docs/results/crossdomain.md); null: none
  photos_max_side: 320       # photos are shrunk (area average) to at most this many pixels on their longer side
  photos_depth: none         # none: photos for RGB models only; rooms: each photo over the depth of a generated
                             # person-free room (real textures for an RGB-D model's negatives)
  clutter: 0                 # generated dead-leaves clutter images (dpm4d_torch.data.clutter, 240 x 320) added as
                             # negatives, over generated rooms' depth for RGB-D models: edges at every scale that
                             # ship with the code; 0: none
  min_size: 48         # smallest strip side (pixels)
  margin_fraction: 0.25      # strips keep this fraction of the person size away from the joints
  random_windows: 2000 # stage-1 random negative windows
  thresh: -1.0         # hard negatives: every root location scoring >= this
  max_per_image: 300   # the most per image and round (see select)
  select: hardest      # hardest: the max_per_image best of each image; spread: max_per_image at evenly spaced
                       # ranks of the score order of all that qualify (the hardest, the least hard and between)
  seed_per_image: null # first round: every image's this many best root locations enter the cache whatever their
                       # score. The stage-1 model scores nearly all background below -1 (8 of 579661 root cells on
                       # the default 26-part run); a first round solved on those few negatives shrank the templates
                       # to the smallest that put the positives at +1, scoring every background cell >= -1
  pose_per_image: 0    # > 0: every round also mines, in every warped positive, this many root locations scoring
                       # >= thresh whose configuration puts some part off its label (IoU <= pose_iou): wrong poses
                       # of the person (a hand on the torso) as hard negatives; 0: off (the reference)
  pose_iou: 0.1
  per_round: null      # negative images mined per round (rotating through all); null: all (the reference)
  cache_size: 12000    # bound of the hard-negative cache (entries: configurations)
  per_configuration: false  # true: a root location's configurations are separate entries (one shared slack); false:
                       # a new configuration at a cached location replaces the old one
  evict_easy: false    # after a round: false keeps entries outside the margin while there is room (the hardest
                       # cache_size stay); true evicts every entry scoring < -1 (voc-dpm)
  cache_pyramids: true # keep the negative images' feature pyramids in memory (fixed backbones)
                       # (the 26-part baseline's mining: by_skeleton.parse26.negatives, at the end)

structured:            # wrong poses of the labelled person as structured-SVM constraints (dpm4d_torch.training.structured):
                       # S(labelled) - S(wrong) >= loss, found each round by loss-augmented inference on the positives
  weight: 1.0          # C x weight x the sum over positives of the worst violation; 0: off (the reference; train=reference)
  loss: per_part       # per_part: for every part, the best configuration with that part off its label must score
                       # loss_per_part below the labelled one; hamming: loss_per_part per part off its label (max_loss cap)
  parts: null          # per_part: the parts (names; null: all but the root)
  root: true           # per_part: also the best configuration with the root off its label, the other parts free: the
                       # skeleton shrunk into the body, head on the chest, that the root-kept searches never show
                       # (A-trained, five seeds: 91.0 / 85.3 on A / B against 88.9 / 79.6; docs/results/crossdomain.md)
  loss_per_part: 1.0
  max_loss: null       # hamming: the cap (null: none; with a cap the search is exact up to max_loss / loss_per_part wrong parts)
  wrong_iou: 0.0       # a part is off its label when its window's IoU with the label box is at most this
  cache_size: 20000    # bound of the constraint cache (the most violated stay; 8000 cut the default run's 16000 and
                       # localised worse: docs/training.md)

stage1:
  steps: 300           # full-batch Adam steps of the rigid templates
  lr: 0.01

sgd:
  C: 0.001              # SVM constant (the reference's 0.002: train=reference and the 26-part baseline keep it); with the
                       # wrong-pose constraints 0.001 generalises better: PCK@0.2 mean of seeds 0-3 96.1 vs 94.75 (docs/training.md)
  pos_weight: 2.0
  prior_C: null        # C while the regulariser is centred on a published model (prior init, or auto with
                       # init_from / init_rgb_from); null: C. The 26-part fine-tuning sets 0.00005 (by_skeleton)
  prior: auto          # the regulariser's centre: zero (½‖w‖², the reference), init (½‖w − w₀‖² about the published
                       # weights of init_from / init_rgb_from, so fine-tuning keeps what they know where the data do not
                       # object), auto (init when starting from a published model, except with the dual solver)
  spring_floor: 0.01     # springs: the dx² and dy² weights are projected to >= this after every step (the reference's 0.01)
  solver: full_batch   # full_batch: each round's problem (fixed latent configurations, convex) minimised by full-batch
                       # Adam steps over all positives and cached negatives, warm-started from the last round's model;
                       # dual: solved in its dual by coordinate descent to a `gap` duality gap, as the reference (one
                       # process; faster, but its models localised worse here: dpm26_rgb PCK@0.2 69 vs 97);
                       # minibatch: `steps` minibatch steps (always for a learned backbone)
  gap: 0.05            # dual: stop at this relative duality gap (the reference's 5 %)
  max_epochs: 50       # dual: the most passes over the examples that can move
  max_steps: 300       # full_batch: the most steps per round
  tol: 0.001           # full_batch: a plateau = `window` steps in which the best objective improved < tol (relative);
  window: 10           #   then the learning rate x `decay`, restarting from the best iterate,
  decay: 0.5
  min_lr_factor: 0.05  #   until it is below this fraction of the initial one
  steps: 150           # minibatch steps per round
  pos_batch: 16
  neg_batch: 32

full_batch_optimizer:  # sgd.solver=full_batch: a fresh one every round
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.003

optimizer:             # sgd.solver=minibatch (and learned backbones)
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.002

by_skeleton:           # per model skeleton, these settings replace the ones above (deep merge; only existing keys)
  parse26:             # dpm26_rgb, the baseline: the reference's training (no wrong-pose constraints, no occluded copies)
    structured: {weight: 0.0}
    positives: {occluders: {copies: 0.0}, size_from: visible}  # the sizing its figures were measured with
    rounds: 4          # its best: 6 rounds took seed 0 from PCK@0.2 97.2 to 45.2 on subject 4 (docs/training.md)
    centre_offsets: false  # the baseline reports box centres, as the reference
    part_size: false   # (an RGB model: no depth to size it by)
    sgd: {C: 0.002, prior_C: 0.00005}  # the reference's C (0.001: docs/results/training.md); fine-tuning PARSE
                       # (init_from) on A / B at 0.00005 keeps 62.7 / 61.7 of its 66.2 PCK@0.2 on real photos,
                       # 63.8 / 59.4 at 0.0001, 51.2 (A) at 0.002 (docs/results/crossdomain.md)
    negatives:         # measured on the default synthetic set, PCK@0.2 mean on subject 4 (docs/training.md "Hard
                       # negatives"): hardest 0-0.2, spread 97.2 (dpm10_rgbd: hardest 88.0, spread 34-50)
      select: spread
      seed_per_image: 150
      per_configuration: true
      max_per_image: 150
      cache_size: 20000
      from_positive_frames: 10  # the strips of every frame (167 images on the default set) collapse it: PCK@0.2 2.1
                                # on A's test subject, every negative root cell above -1 after 4 rounds; 10 frames: 86.7
