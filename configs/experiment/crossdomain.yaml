# @package _global_
# Cross-domain benchmark: every model is tested on a domain it was not trained or tuned on.
# Two synthetic domains that differ in every setting the generator varies (bodies, clothes,
# skin, rooms, furniture, counters, camera height / tilt / distance, close and truncated
# people, lighting, activities, sensor noise): data=synthetic (A, the default, with person-
# free frames) and data=synthetic_b (B, none, as real CAD-60), both directions, beside the
# in-domain rows and the published PARSE model, which was trained on neither. The real-photo
# check of the RGB models is `python -m dpm4d_torch.evaluation.realphotos` (docs/results/).
# python eval.py +experiment=crossdomain        (trains six models: about 65 min on 2 cores)
experiment:
  name: crossdomain
  title: "Cross-domain: trained on one synthetic domain, tested on the other"
  data_note: >-
    The test subject of each domain (A: subject 6, 6 videos; B: subject 4, 3 videos), and the
    held-out sets of each domain (new people, rooms and videos of the same generator: 60 videos,
    240 frames). A = configs/data/synthetic.yaml,
    B = configs/data/synthetic_b.yaml (the same renderer with other settings; see its header);
    A held-out = configs/data/synthetic_heldout.yaml, B held-out = configs/data/synthetic_b_heldout.yaml.
  common: []
  model_cache: null
  columns: []
  rows:
    - {name: parse_on_b, label: "PARSE (published) on B", checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false, data=synthetic_b]}
    - {name: ours_b_on_b, label: "Ours, trained on B, on B",
       overrides: [model=dpm10_rgbd, data=synthetic_b]}
    - {name: dpm26_b_on_b, label: "DPM-26, trained on B, on B",
       overrides: [model=dpm26_rgb, features=hog, segmentation.train=false, segmentation.test=false, data=synthetic_b]}
    - {name: ours_a_on_b, label: "Ours, trained on A, on B",
       overrides: [model=dpm10_rgbd, data=synthetic], test: [data=synthetic_b]}
    - {name: ours_b_on_a, label: "Ours, trained on B, on A",
       overrides: [model=dpm10_rgbd, data=synthetic_b], test: [data=synthetic]}
    - {name: parse_ft_a_on_b, label: "PARSE fine-tuned on A, on B",
       overrides: [model=dpm26_rgb, features=hog, segmentation.train=false, segmentation.test=false, data=synthetic,
                   "train.init_from=shared:refdata/pose-release/v1.4/PARSE_model.mat"], test: [data=synthetic_b]}
    - {name: ours_a_on_a, label: "Ours, trained on A, on A",
       overrides: [model=dpm10_rgbd, data=synthetic]}
    - {name: parse_on_a, label: "PARSE (published) on A", checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false, data=synthetic]}
    # the held-out sets: the models above (the same training configs: trained once), 60 new videos each
    - {name: ours_a_on_a_heldout, label: "Ours, trained on A, on A held-out",
       overrides: [model=dpm10_rgbd, data=synthetic], test: [data=synthetic_heldout]}
    - {name: ours_a_on_b_heldout, label: "Ours, trained on A, on B held-out",
       overrides: [model=dpm10_rgbd, data=synthetic], test: [data=synthetic_b_heldout]}
    - {name: ours_b_on_b_heldout, label: "Ours, trained on B, on B held-out",
       overrides: [model=dpm10_rgbd, data=synthetic_b], test: [data=synthetic_b_heldout]}
    - {name: ours_b_on_a_heldout, label: "Ours, trained on B, on A held-out",
       overrides: [model=dpm10_rgbd, data=synthetic_b], test: [data=synthetic_heldout]}
    # a user's set mixed with the generated one (data.mix_with): trained once, tested on B, B held-out, A held-out
    - {name: ours_ba_on_b, label: "Ours, trained on B + A (data.mix_with), on B",
       overrides: [model=dpm10_rgbd, data=synthetic_b, "data.mix_with=[synthetic]"]}
    - {name: ours_ba_on_b_heldout, label: "Ours, trained on B + A, on B held-out",
       overrides: [model=dpm10_rgbd, data=synthetic_b, "data.mix_with=[synthetic]"], test: [data=synthetic_b_heldout]}
    - {name: ours_ba_on_a_heldout, label: "Ours, trained on B + A, on A held-out",
       overrides: [model=dpm10_rgbd, data=synthetic_b, "data.mix_with=[synthetic]"], test: [data=synthetic_heldout]}
    - {name: parse_on_a_heldout, label: "PARSE (published) on A held-out", checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false, data=synthetic_heldout]}
    - {name: parse_on_b_heldout, label: "PARSE (published) on B held-out", checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false, data=synthetic_b_heldout]}
  compare: [parse_on_b, ours_a_on_b]
  paper: null             # a benchmark of this project: the paper has no such table
