# MSER foreground segmentation of the depth map (paper §2.2, eqs. 5-6; Table 1).
# `train` / `test` switch it on for training and for test images independently (the four
# rows of Table 1); the rest are dpm4d_torch.segmentation.mser.MSERSettings fields (see its
# module docstring for each step). Consumers strip train/test before instantiate() or pass
# them through (MSERSegmenter accepts both).
_target_: dpm4d_torch.segmentation.mser.MSERSegmenter
train: true
test: true
camera: null                # null: CAD-60's Kinect v1 camera, resized to the frame
near: 300.0                 # mm -> grey 0 (linear to far -> 254; holes and floor -> 255)
far: 8000.0
delta: 4                    # MSER delta of eq. 5, grey levels (1 level = 30.3 mm)
min_area: 0.002             # fraction of the image
max_area: 0.5               # T of eq. 6: regions with |R| > T are removed (fraction of the image)
max_variation: 0.5          # stability threshold on eq. 5
median: true                # 3x3 median of the 8-bit image
remove_floor: true          # RANSAC floor plane (nothing below it) removed before MSER
floor_tol: 50.0             # mm
floor_max_tilt_deg: 50.0
floor_min_fraction: 0.03
floor_max_below: 0.01
ransac_iterations: 64
ransac_points: 2000
seed: 0
min_person_area_m2: 0.08    # person rule: metric area |R| z^2 / (fx fy)
max_person_area_m2: 2.5
min_person_height: 450.0    # mm, bounding-box height at the region's median depth
max_person_height: 2400.0
max_person_width: 2200.0
max_depth_spread: 1200.0    # mm, 5-95 % depth range inside the region
max_depth_jump: 150.0       # mm: regions are split at depth jumps (occluders); 0 = off
max_fill_ratio: 0.75        # area / bounding box above this: a box or wall strip, not a person
reject_corner_regions: true
fill_holes: true            # enclosed no-reading holes join the mask
max_pixels: 120000          # larger frames are processed at an integer stride
max_levels: 4               # extra thresholds at depth-histogram valleys
cut_regions: true           # the thresholds again with the far sides of depth jumps removed: a person behind a
                            # counter that fills half the frame is a region of its own
fallback: true              # where no region passes the person rule, judge the frame again with regions touching
                            # two adjacent borders allowed (a close person cut by the frame) and the height limit
                            # below (head and shoulders above a counter); docs/results/crossdomain.md
fallback_min_person_height: 250.0  # mm
attach_near_fragments: true   # small pieces nearer than the person, within 3 px of the mask, join it (a hand reaching towards the camera)
near_fragment_min_area_m2: 0.003  # ... from this metric area (the mixed pixels along an occluder's edge are smaller)
train_overrides:             # settings replaced where training images are segmented
  attach_near_fragments: false  # trained with it: PCK@0.2 up, PCK@0.1 and APK down (docs/results/crossdomain.md)
