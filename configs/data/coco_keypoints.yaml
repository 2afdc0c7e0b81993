# Labelled people of real photos in COCO keypoints format (also COCO-style files such as
# JHMDB's), one crop per person scaled to a person height of 200 px
# (dpm4d_torch.data.coco). RGB only, no depth, no subjects: evaluation of RGB models
# (python eval.py data=coco_keypoints data.root=DIR checkpoint=...) and RGB positives.
# Built as instantiate(cfg.data.dataset, root=cfg.data.root).
root: ???                 # the image folder (images' file_name is relative to it)
mix_with: []              # other data sets whose training frames (and person-free frames) join this one's in
                          # training: data config names (e.g. [synthetic]), YAML files or data config mappings
mix_frames: null          # at most this many frames of each mixed set (evenly spaced); null: all
dataset:
  _target_: dpm4d_torch.data.coco.COCOKeypointsDataset
  annotations: null       # the JSON file (relative to root unless absolute); null: the one *.json in root
  joint_map: null         # configs/data/joint_maps/<name>.yaml; null: the one whose source is the file's keypoint names
  height: 200             # person height in the crop, pixels
  margin: 0.2             # fraction of the person height added on every side of its labelled keypoints
