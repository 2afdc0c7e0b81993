# CAD-60 (Cornell Activity Dataset) in the layout of shared/refdata/cad60/FORMAT.md.
# Built as instantiate(cfg.data.dataset, root=cfg.data.root, subjects=cfg.data.train_subjects).
root: ???                 # folder holding data1..data4 (and optionally camera.json)
train_subjects: [1, 2, 3]
test_subjects: [4]
mix_with: [synthetic]     # other data sets whose training frames (and person-free frames) join this one's in
                          # training: data config names, YAML files or data config mappings; the generated set (90
                          # training frames, generated on first use) raised a CAD-60-layout set's own held-out frames
                          # from 70.4 to 76.1 PCK@0.2 and the generated held-out set's from 74.1 to 83.3 (seeds 0-2,
                          # with the size band; docs/results/crossdomain.md) at twice the training time; []: this set's
                          # frames alone
mix_frames: null          # at most this many frames of each mixed set (evenly spaced); null: all
dataset:
  _target_: dpm4d_torch.data.cad60.CAD60Dataset
  strict: true            # false: skip malformed frames, listed in dataset.skipped, with a warning
  depth_scale: null       # mm per depth-PNG unit; null: 16-bit = mm, 8-bit = 20000/255 (Cornell's tool)
  camera: null            # null: root/camera.json if present, else FORMAT.md model B (cad60_rig())
