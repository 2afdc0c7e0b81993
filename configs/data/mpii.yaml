# Labelled people of real photos in MPII Human Pose's list format (a JSON list of
# {image, joints, joints_vis, center, scale}), one crop per person scaled to a person height
# of 200 px (dpm4d_torch.data.mpii). RGB only, no depth, no subjects.
# Built as instantiate(cfg.data.dataset, root=cfg.data.root).
root: ???                 # the image folder (entries' image is relative to it)
mix_with: []              # other data sets whose training frames (and person-free frames) join this one's in
                          # training: data config names (e.g. [synthetic]), YAML files or data config mappings
mix_frames: null          # at most this many frames of each mixed set (evenly spaced); null: all
dataset:
  _target_: dpm4d_torch.data.mpii.MPIIDataset
  annotations: null       # the JSON file (relative to root unless absolute); null: the one *.json in root
  joint_map: mpii16       # configs/data/joint_maps/mpii16.yaml
  height: 200
  margin: 0.2
