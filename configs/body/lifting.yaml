# Settings of the lifting step (Algorithm 1 lines 11-12), read by
# dpm4d_torch.kinematics.lifting.load_lifting_settings() and used by make_lifter() (the
# evaluation pipeline's lifter). Field meanings: lifting.LiftingSettings. Units: mm, pixels, rad.
# The values equal LiftingSettings' defaults except scale_to_torso (one body config for
# subjects of any size, so the link lengths follow each frame's torso) and near_window /
# near_band (the nearest-surface hand hypothesis, chosen with eval.parts_on_depth on a tuning
# draw of the generator: docs/results/crossdomain.md).
window: 5                 # robust depth window (px, odd)
band: 150.0               # near-mode band (mm)
near_quantile: 0.1
swivel_steps: 13          # coarse swivel samples per elbow branch
refine_steps: 9
refine_rounds: 1
free_scale: 50.0          # free-space cost: min(e, free_cap) / free_scale per sphere
free_cap: 300.0
occluded_weight: 0.1
occluded_free: 0.0
hole_cost: 1.0
background_cost: 6.0
tolerance: 15.0           # width of the on-surface reward (mm)
surface_bonus: 0.5
swivel_prior: 0.05
depth_search: 40.0        # hand/foot moved along its ray by up to this (mm)
base_depth_search: 80.0   # shoulder/hip likewise
depth_steps: 5
depth_prior: 0.0
scale_to_torso: true
torso_length: image       # scale_to_torso's torso: min(lifted 3-D, image length at the torso's depth); "3d": lifted only
torso_band: 150.0         # a shoulder/hip lifted > this (mm) off the torso's depth (an arm across/ahead of the chest,
                          # a hand before the hip) is re-lifted from the readings within the band; 0: off. Generator
                          # videos 0-39 / 40-71, true ends, smoothing on: elbow/knee > 100 mm 7.3% -> 1.1% / 6.8% -> 1.8%
                          # (shoulders only, band 100: 1.1% / 1.4%, 150: 1.2% / 2.2%, 250: 2.1% / 2.3%); 150 leaves room
                          # for a turned torso's shoulders (~175 sin(yaw) mm)
mirrored_labels: false    # true for NITE labels that name the image side
retry_window: 15
implausible: 1.3
detected_weight: 2.0      # evidence of detected 2-D elbows/knees, where the model has them
detected_sigma: 5.0
detected_cap: 10.0
push_to_centre: true
empty_retry: true         # a hand/foot with no reading in its window: lifted again with retry_window
occluded_ends: search     # a hand/foot with no reading even then (behind an occluder): its depth along its ray is
                          # searched with the limb; the limb is not inferred (no end, no angles, never a
                          # made-up joint) but where >= occluded_min_spheres spheres of the upper arm / thigh lie on
                          # the observed surface its elbow/knee is given ("partial"). "none": nothing; "base": the
                          # end at the shoulder's/hip's depth (an assumed depth). T10v2 on subject 4 (a box before
                          # the legs in its second video), knee PCK@0.2: none 50, search 91 (min spheres 1: 96, 3: 83,
                          # 4: 70; the first sphere sits at the hip), base 100; baseline's detected knees 98
occluded_search: 400.0    # mm either side of the shoulder's/hip's depth
occluded_min_spheres: 2
far_depth: 300.0          # a hand/foot (shoulder/hip) whose depth puts it > this (mm) beyond its limb's reach from its
                          # shoulder/hip (the TORSO joint) is off the body (a wall or object reading): NaN, limb not inferred
short_leg: 0.0            # > 0: a foot lifted nearer its hip than this x (a2 + a3) is taken for no leg's end (the
                          # detection stopped where an occluder or the segmentation cut the shin) and handled as
                          # hidden (occluded_ends). Off: a seated or bent leg comes as near (natural knee range:
                          # 0.64). Measured in docs/results/kinematics.md (0.8 helps standing test subjects' knees)
short_arm: 0.0            # the same for hands (true hands come within 0.4 of the shoulder)
partial_search: upper     # the elbow/knee of a limb whose end is hidden: "upper": from the upper arm / thigh alone
                          # (q1 x q2 grid of upper_steps each within the limits, + upper_prior x sum ((q - m) / w)^2
                          # towards the middle m of the natural range, half-width w); "ray": the whole limb with
                          # the end searched along its detected ray. Six 10-part models on both synthetic domains'
                          # test subjects (docs/results/kinematics.md): knees given 0.71 -> 0.92 of B's frames
upper_steps: 9
upper_prior: 0.3
mid_2d_fallback: none     # 2-D elbow/knee of a limb not inferred: NaN; detected: the input's; midpoint: that, else
                          # mid shoulder-hand / hip-foot
# The lifting's further evidence (LiftingSettings docstring). Measured on Table 2 (T10v2 and its
# seeds 1-3, elbow PCK@0.2): none 79/41/44/15; collision 88/63/82/19 (the default); with it,
# + self_occlusion 88/75/82/21 (knees 95/88/92/89 against 91/88/90/89); + near_window 21
# (hands) 89/68/80/58 (wrists 74/38/47/20 against 74/36/48/22). The random-pose bench scene
# (true ends; some of its poses have the true arm inside the torso) goes 20.2 -> 21.1 mm with
# collision, 25.8 with all three, and self_occlusion and near_window cost 2-4x the lifting
# time, so only the collision test is on.
collision_weight: 1.0     # arm spheres inside the torso's: cost per 50 mm of penetration
collision_margin: 20.0    # mm of tolerated overlap (soft tissue)
self_occlusion: false
near_window: 31           # a second hand hypothesis at the nearest surface (px window; 0: off). With the hands on the
near_band: 15.0           # depth (eval.parts_on_depth 0.1), on the tuning draw (5 models): PCK@0.2 85.0 -> 85.4,
                          # PCK@0.1 71.4 -> 73.8, elbows 154 -> 132 mm, wrists 191 -> 148 mm
near_feet: false
# Temporal smoothing of the elbow/knee choice over a video (LiftingSettings.temporal_*): acts
# only where the frames come with video keys in time order (evaluation.run.evaluate passes
# (subject, video) to the pipeline); single frames and keyless calls are solved alone.
# Transition cost temporal_weight * min(|dv|^2 / temporal_sigma^2, temporal_cap), v = elbow
# (knee) minus shoulder (hip), mm. Off: temporal_weight 0 (eval.py +kinematics.settings.temporal_weight=0).
# Chosen on the synthetic generator's videos (16 videos x 20 frames, torso-scaled default body,
# true ends): elbow/knee median 33.2 -> 30.1 mm (w 1: 30.6, 4: worse than 2).
temporal_weight: 2.0
temporal_sigma: 40.0
temporal_cap: 4.0
