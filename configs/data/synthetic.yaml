# Synthetic Kinect-like RGB-D people, written in CAD-60 layout.
# `make demo` / training call dpm4d_torch.data.synthetic.ensure_dataset(root, **generate)
# which generates the dataset on first use (and skips when a complete one with the same
# parameters exists), then the dataset is built as instantiate(dataset, root=..., subjects=...).
root: ${oc.env:DPM4D_DATA,data}/synthetic
train_subjects: [1, 2, 3, 4, 5]
test_subjects: [6]
mix_with: []              # other data sets whose training frames (and person-free frames) join this one's in
                          # training: data config names (e.g. [synthetic]), YAML files or data config mappings
mix_frames: null          # at most this many frames of each mixed set (evenly spaced); null: all
dataset:
  _target_: dpm4d_torch.data.cad60.CAD60Dataset
generate:
  subjects: 6          # many people in many short videos: five training subjects x 6 videos x 3 frames trained
  videos: 6            # models that scored 84.4 / 73.3 on the held-out sets against 81.6 / 71.9 for three
  frames: 3            # subjects x 9 x 3, and 73.6 / 66.7 for three x 3 x 8 (5 seeds; docs/results/crossdomain.md)
  seed: 0
  empty_frames: 20

# The body's polisphere layout: configs/body/polisphere.yaml (a `polisphere:` block here
# would replace it for this generator).

# The generator's settings (dpm4d_torch.data.synthetic). Units: mm, degrees, seconds,
# colours RGB in [0, 1]. Ranges [low, high] are sampled uniformly per subject / video.
generator:
  body: default                  # configs/body/<name>.yaml: the kinematic body model
  image: {width: 320, height: 240}
  fps: 15                        # frames per second of the motion (CAD-60 is ~30)
  subject:
    height: [1550, 1900]
    limb_scale: [0.95, 1.05]     # per-limb-length factor around the body config
    shoulder_scale: [0.92, 1.10] # shoulder width factor
    hip_scale: [0.92, 1.12]      # hip width factor
    radius_scale: [0.92, 1.12]   # build (thin / heavy)
    skin: [[0.93, 0.78, 0.66], [0.84, 0.65, 0.52], [0.70, 0.50, 0.37], [0.50, 0.34, 0.24], [0.34, 0.23, 0.16]]
    shirt: [[0.80, 0.12, 0.12], [0.12, 0.30, 0.75], [0.15, 0.55, 0.25], [0.92, 0.92, 0.90],
            [0.95, 0.75, 0.15], [0.35, 0.35, 0.38], [0.55, 0.20, 0.60], [0.95, 0.50, 0.20]]
    trousers: [[0.10, 0.12, 0.25], [0.20, 0.20, 0.22], [0.45, 0.35, 0.22], [0.60, 0.60, 0.58], [0.12, 0.25, 0.45]]
    shoes: [[0.08, 0.08, 0.08], [0.35, 0.22, 0.12], [0.85, 0.85, 0.85]]
    textures: [plain, stripes, checks, noise]
    texture_period: [40, 110]    # stripe / check period on the body surface
    short_sleeves: 0.35          # probability that the forearms are bare (skin)
  scene:
    camera_height: [800, 1800]
    camera_pitch: [-6, 6]        # degrees, added to the pitch that aims at mid-body height
    distance: [2300, 3600]       # TORSO z from the camera at the start
    close: 0.25                  # probability that the person stands close (close_distance) and only the
    close_distance: [1500, 2200] #   torso need be in view: head, hands or feet may leave the frame
    max_distance: 4300           # pushed back up to this to keep the whole body in view
    lateral: [-450, 450]
    margin_px: 2                 # the body's projection stays this far inside the image
    back_wall_gap: [500, 1800]   # wall beyond the person
    side_wall: 0.6               # probability of a side wall
    side_wall_x: [1300, 2200]
    ceiling: 2600
    furniture: 0.8               # probability of furniture boxes
    occluder: 0.4                # probability that a box stands in front of the legs
    counter: 0.2                 # probability of a counter or desk between camera and person, up to the waist
    counter_height: [850, 1000]
    wall: [[0.86, 0.84, 0.78], [0.75, 0.80, 0.85], [0.88, 0.80, 0.65], [0.70, 0.75, 0.68], [0.93, 0.93, 0.93]]
    floor: [[0.55, 0.38, 0.22], [0.70, 0.60, 0.45], [0.45, 0.45, 0.47], [0.30, 0.22, 0.16]]
    wood: [[0.50, 0.32, 0.18], [0.72, 0.55, 0.36], [0.35, 0.25, 0.18], [0.85, 0.85, 0.82]]
    light_azimuth: [-60, 60]     # light direction: azimuth about the vertical, elevation above horizon
    light_elevation: [25, 70]
    ambient: [0.3, 0.5]
  kinect:
    # Disparity model of a Kinect v1 (Khoshelham & Elberink 2012): z = f b / d with the IR
    # camera's f = 580 px (640x480), baseline b = 75 mm; d is quantised to 1/8 px and
    # carries Gaussian noise sigma_d, so sigma_z ~ z^2 sqrt(sigma_d^2 + step^2/12) / (f b)
    # = 1.42e-6 z^2 mm (z mm) with the values below (12.8 mm at 3 m).
    focal_px: 580.0
    baseline_mm: 75.0
    disparity_step_px: 0.125
    disparity_noise_px: 0.05
    min_mm: 500.0                # no reading nearer / farther
    max_mm: 4500.0
    shadow: true                 # projector shadow band on the left of foreground edges
    edge_jump_mm: 80.0           # neighbours this far apart in depth are an edge...
    edge_drop: 0.5               # ...and lose their reading with this probability
    random_drop: 0.003           # sparse random missing pixels
    border_px: [3, 6]            # zero bands [top, right], as in CAD-60's registered depth (registered rig only)
  rgb_noise: 2.0                 # Gaussian sensor noise, 8-bit levels
  rgb_blur: 0.6                  # sigma (px) of the colour camera's blur (0 = sharp)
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
  sway: 4.0
  jitter: 0.15
  activities:
    waving:
      right_arm: {q1: [-125, 20, 0.9], q2: [10, 5, 0.5], q3: [25, 15, 1.8, 90]}
      head: {yaw: [0, 8, 0.3]}
    reaching:
      left_arm: {q1: [12, 6, 0.4], q2: [55, 35, 0.4], q3: [45, 35, 0.4, 180]}
      root: {lean: [5, 5, 0.4]}
    arms crossing:
      left_arm: {q1: [70, 12, 0.35], q2: [65, 25, 0.35], q3: [95, 30, 0.35]}
      right_arm: {q1: [-70, 12, 0.35], q2: [65, 25, 0.35], q3: [95, 30, 0.35]}
    stepping:
      left_leg: {q2: [18, 18, 0.6], q3: [-25, 22, 0.6, 90]}
      right_leg: {q2: [18, 18, 0.6, 180], q3: [-25, 22, 0.6, 270]}
      left_arm: {q2: [5, 15, 0.6, 180]}
      right_arm: {q2: [5, 15, 0.6]}
      root: {x: [0, 180, 0.3]}
    turning:
      root: {yaw: [0, 35, 0.3]}
      left_arm: {q1: [20, 8, 0.3], q2: [10, 20, 0.6]}
      right_arm: {q1: [-20, 8, 0.3], q2: [10, 20, 0.6, 180]}
    talking on the phone:
      right_arm: {q1: [-20, 4, 0.2], q2: [30, 5, 0.2], q3: [140, 4, 0.3]}
      left_arm: {q2: [30, 20, 0.5], q3: [60, 30, 0.7]}
      head: {yaw: [0, 15, 0.25], pitch: [0, 6, 0.4]}
    stretching:
      left_arm: {q1: [60, 50, 0.3], q3: [30, 25, 0.3]}
      right_arm: {q1: [-60, 50, 0.3], q3: [30, 25, 0.3]}
      left_leg: {q1: [8, 8, 0.3]}
      right_leg: {q1: [-8, 8, 0.3]}
    cooking:                     # hands busy in front of the body, at counter height
      left_arm: {q1: [15, 8, 0.5], q2: [40, 12, 0.5], q3: [70, 20, 0.7]}
      right_arm: {q1: [-15, 8, 0.5, 90], q2: [40, 12, 0.5, 90], q3: [70, 20, 0.7, 90]}
      root: {lean: [8, 4, 0.3], x: [0, 120, 0.15]}
    writing on whiteboard:
      right_arm: {q1: [-30, 12, 0.4], q2: [110, 15, 0.6], q3: [30, 15, 0.8]}
      root: {yaw: [35, 10, 0.2]}
      head: {yaw: [25, 10, 0.3]}
    drinking water:
      right_arm: {q1: [-15, 5, 0.2], q2: [35, 15, 0.25], q3: [125, 15, 0.25]}
      head: {pitch: [-8, 6, 0.25]}
    sitting at a desk:           # seat: a chair under the thighs (the feet stay on the floor)
      seat: true
      left_leg: {q2: [88, 4, 0.2], q3: [-88, 6, 0.2]}
      right_leg: {q2: [88, 4, 0.2, 90], q3: [-88, 6, 0.2, 90]}
      left_arm: {q2: [45, 10, 0.4], q3: [80, 20, 0.5]}
      right_arm: {q2: [45, 10, 0.4, 180], q3: [80, 20, 0.5, 180]}
    relaxing on couch:
      seat: true
      left_leg: {q2: [80, 5, 0.15], q3: [-75, 8, 0.15]}
      right_leg: {q2: [80, 5, 0.15, 90], q3: [-75, 8, 0.15, 90]}
      left_arm: {q1: [25, 10, 0.2], q2: [15, 10, 0.2], q3: [60, 20, 0.25]}
      right_arm: {q1: [-25, 10, 0.2], q2: [15, 10, 0.2], q3: [60, 20, 0.25]}
      root: {lean: [-8, 3, 0.2]}
    random: random               # every limb joint: random sinusoids over its natural range
