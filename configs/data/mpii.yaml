# Labelled people of real photos in MPII Human Pose's list format (a JSON list of
# {image, joints, joints_vis, center, scale}), one crop per person scaled to a person height
# of 200 px (dpm4d_torch.data.mpii). RGB only, no depth, no subjects.
# Built as instantiate(cfg.data.dataset, root=cfg.data.root).
root: ???                 # the image folder (entries' image is relative to it)
dataset:
  _target_: dpm4d_torch.data.mpii.MPIIDataset
  annotations: null       # the JSON file (relative to root unless absolute); null: the one *.json in root
  joint_map: mpii16       # configs/data/joint_maps/mpii16.yaml
  height: 200
  margin: 0.2
