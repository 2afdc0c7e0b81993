# A second synthetic domain, for the cross-domain benchmark (configs/experiment/crossdomain.yaml):
# the same CAD-60 layout and camera model, but every setting the generator varies is drawn from
# other ranges and palettes than configs/data/synthetic.yaml's: other bodies and clothes, rooms,
# camera heights, tilts and distances (more people close enough to leave the frame), lighting,
# counters and desks, CAD-60's own activities, a noisier sensor and softer colour camera, and
# no person-free frames (as real CAD-60). It shares the renderer (polisphere bodies in box
# rooms), so it tests generalisation across settings, not across renderers; the real photos
# (data=coco_keypoints) and the Kinect v2 frame of ../shared are the domains of other origin.
root: ${oc.env:DPM4D_DATA,data}/synthetic_b
train_subjects: [1, 2, 3]
test_subjects: [4]
mix_with: []              # other data sets whose training frames (and person-free frames) join this one's in
                          # training: data config names (e.g. [synthetic]), YAML files or data config mappings
mix_frames: null          # at most this many frames of each mixed set (evenly spaced); null: all
dataset:
  _target_: dpm4d_torch.data.cad60.CAD60Dataset
generate:
  subjects: 4
  videos: 3
  frames: 10
  seed: 101
  empty_frames: 0
  config: synthetic_b   # configs/data/synthetic_b.yaml (this file) holds the generator below

# The body's polisphere layout: configs/body/polisphere.yaml (a `polisphere:` block here
# would replace it for this generator).

# The generator's settings (dpm4d_torch.data.synthetic). Units: mm, degrees, seconds,
# colours RGB in [0, 1]. Ranges [low, high] are sampled uniformly per subject / video.
generator:
  body: default                  # configs/body/<name>.yaml: the kinematic body model
  image: {width: 320, height: 240}
  fps: 10                        # frames per second of the motion (CAD-60 is ~30)
  subject:
    height: [1500, 1950]
    limb_scale: [0.90, 1.10]     # per-limb-length factor around the body config
    shoulder_scale: [0.88, 1.15] # shoulder width factor
    hip_scale: [0.90, 1.18]      # hip width factor
    radius_scale: [0.85, 1.28]   # build (thin / heavy)
    skin: [[0.96, 0.84, 0.74], [0.88, 0.70, 0.58], [0.76, 0.56, 0.42], [0.60, 0.42, 0.30], [0.42, 0.28, 0.20], [0.28, 0.19, 0.13]]
    shirt: [[0.10, 0.50, 0.50], [0.45, 0.08, 0.15], [0.45, 0.50, 0.18], [0.95, 0.60, 0.70],
            [0.08, 0.10, 0.30], [0.40, 0.26, 0.16], [0.07, 0.07, 0.08], [0.85, 0.80, 0.65]]
    trousers: [[0.62, 0.55, 0.40], [0.05, 0.05, 0.06], [0.25, 0.35, 0.55], [0.35, 0.10, 0.10], [0.30, 0.32, 0.28]]
    shoes: [[0.20, 0.20, 0.25], [0.55, 0.35, 0.20], [0.90, 0.20, 0.15]]
    textures: [plain, stripes, checks, noise]
    texture_period: [18, 60]     # stripe / check period on the body surface
    short_sleeves: 0.60          # probability that the forearms are bare (skin)
  scene:
    camera_height: [1000, 1400]
    camera_pitch: [-3, 9]        # degrees, added to the pitch that aims at mid-body height
    distance: [1800, 3500]       # TORSO z from the camera at the start
    close: 0.35                  # probability that the person stands close (close_distance) and only the
    close_distance: [1500, 2000] #   torso need be in view: head, hands or feet may leave the frame
    max_distance: 4000           # pushed back up to this to keep the whole body in view
    lateral: [-700, 700]
    margin_px: 2                 # the body's projection stays this far inside the image
    back_wall_gap: [300, 1200]   # wall beyond the person
    side_wall: 0.8               # probability of a side wall
    side_wall_x: [1000, 1800]
    ceiling: 2400
    furniture: 0.95              # probability of furniture boxes
    occluder: 0.3                # probability that a box stands in front of the legs
    counter: 0.35                # probability of a counter or desk between camera and person, up to the waist
    counter_height: [880, 1050]
    wall: [[0.55, 0.62, 0.70], [0.72, 0.55, 0.50], [0.60, 0.66, 0.50], [0.45, 0.45, 0.52], [0.80, 0.72, 0.60]]
    floor: [[0.35, 0.40, 0.50], [0.62, 0.30, 0.22], [0.80, 0.78, 0.72], [0.25, 0.28, 0.25]]
    wood: [[0.60, 0.40, 0.25], [0.25, 0.18, 0.12], [0.92, 0.90, 0.85], [0.40, 0.42, 0.45], [0.70, 0.20, 0.15]]
    light_azimuth: [-90, 90]     # light direction: azimuth about the vertical, elevation above horizon
    light_elevation: [10, 50]
    ambient: [0.2, 0.6]
  kinect:
    # Disparity model of a Kinect v1 (Khoshelham & Elberink 2012): z = f b / d with the IR
    # camera's f = 580 px (640x480), baseline b = 75 mm; d is quantised to 1/8 px and
    # carries Gaussian noise sigma_d, so sigma_z ~ z^2 sqrt(sigma_d^2 + step^2/12) / (f b)
    # = 1.42e-6 z^2 mm (z mm) with the values below (12.8 mm at 3 m).
    focal_px: 580.0
    baseline_mm: 75.0
    disparity_step_px: 0.125
    disparity_noise_px: 0.08
    min_mm: 450.0                # no reading nearer / farther
    max_mm: 4000.0
    shadow: true                 # projector shadow band on the left of foreground edges
    edge_jump_mm: 60.0           # neighbours this far apart in depth are an edge...
    edge_drop: 0.7               # ...and lose their reading with this probability
    random_drop: 0.010           # sparse random missing pixels
    border_px: [2, 8]            # zero bands [top, right], as in CAD-60's registered depth (registered rig only)
  rgb_noise: 4.0                 # Gaussian sensor noise, 8-bit levels
  rgb_blur: 1.0                  # sigma (px) of the colour camera's blur (0 = sharp)
  unregistered:
    # depth camera of the optional unregistered rig: 25 mm to the left of the RGB camera,
    # slightly longer focal length, offset principal point
    offset_mm: [-25.0, 0.0, 0.0]
    focal_scale: 1.04
    principal_offset_px: [2.0, -1.5]
  collision_margin: 15.0         # mm of overlap tolerated between non-adjacent parts
  # Motions: per limb joint (q1..q6, body config convention: q1 abduction, q2 flexion,
  # q3 elbow / knee) and per root / head degree of freedom, [mean, amplitude, frequency Hz,
  # phase deg] of a sinusoid (phase optional); unlisted limb joints stay near `rest` with a
  # slow sway of `sway` degrees. Means and amplitudes are jittered per video by `jitter`,
  # and every angle is clipped to the body's joint limits (`random` samples the natural ranges).
  rest:
    left_arm: [11, 5, 15, 0, 0, 0]
    right_arm: [-11, 5, 15, 0, 0, 0]
    left_leg: [2, 2, -4, 0, 0, 0]
    right_leg: [-2, 2, -4, 0, 0, 0]
  sway: 6.0
  jitter: 0.25
  activities:                    # CAD-60's activities (other motions than synthetic.yaml's)
    cooking (chopping):
      left_arm: {q1: [10, 5, 0.3], q2: [35, 8, 0.3], q3: [85, 10, 0.4]}
      right_arm: {q1: [-12, 6, 1.2], q2: [38, 10, 1.5], q3: [80, 25, 1.5]}
      root: {lean: [12, 3, 0.2]}
    cooking (stirring):
      right_arm: {q1: [-25, 15, 0.8], q2: [45, 12, 0.8, 90], q3: [70, 15, 0.8]}
      left_arm: {q2: [20, 10, 0.3]}
      root: {lean: [10, 3, 0.2], yaw: [-10, 10, 0.15]}
    writing on whiteboard:
      left_arm: {q1: [30, 15, 0.5], q2: [100, 20, 0.5], q3: [40, 20, 0.7]}
      root: {yaw: [-40, 12, 0.2]}
      head: {yaw: [-25, 10, 0.2]}
    talking on the phone:
      left_arm: {q1: [20, 4, 0.2], q2: [30, 5, 0.2], q3: [140, 4, 0.3]}
      right_arm: {q1: [-20, 10, 0.3], q2: [20, 15, 0.4]}
      head: {yaw: [0, 20, 0.2]}
    drinking water:
      left_arm: {q1: [15, 5, 0.25], q2: [40, 20, 0.3], q3: [120, 20, 0.3]}
      head: {pitch: [-10, 8, 0.3]}
    brushing teeth:
      right_arm: {q1: [-20, 6, 1.8], q2: [25, 5, 0.3], q3: [135, 6, 2.0]}
      head: {pitch: [5, 4, 0.3]}
    working on computer:
      seat: true
      left_leg: {q2: [85, 5, 0.15], q3: [-80, 8, 0.15]}
      right_leg: {q2: [85, 5, 0.15, 90], q3: [-80, 8, 0.15, 90]}
      left_arm: {q2: [55, 6, 0.6], q3: [95, 10, 0.9]}
      right_arm: {q2: [55, 6, 0.6, 90], q3: [95, 10, 0.9, 90]}
      root: {lean: [10, 4, 0.2]}
    talking on couch:
      seat: true
      left_leg: {q2: [75, 5, 0.2], q3: [-70, 10, 0.2]}
      right_leg: {q2: [75, 5, 0.2, 90], q3: [-70, 10, 0.2, 90]}
      right_arm: {q1: [-30, 20, 0.5], q2: [30, 25, 0.6], q3: [60, 30, 0.6]}
      root: {lean: [-10, 3, 0.2], yaw: [20, 15, 0.2]}
    random: random
