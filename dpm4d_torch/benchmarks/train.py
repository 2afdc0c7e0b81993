"""Training benchmark: ``python -m dpm4d_torch.bench train [--repeats N] [--dtype float32|float64|both] [--active A]``.

Times the kernels of a stage-2 round of :mod:`dpm4d_torch.training.run` on the
default model's sizes (dpm10 skeleton, 6 types, 5 x 5 templates, 64 RGB-D HOG channels):

- ``sgd_step``: one minibatch step (16 positives + 32 negatives as cached feature crops,
  ``score_configuration`` forward and backward, Adam step, spring projection);
- ``relabel16``: latent positives of 16 warped 140 x 140 crops (pyramid + constrained
  inference, types fixed, IoU > 0.3);
- ``mine1``: hard negatives of one 320 x 240 person-free image (pyramid + detection of every
  root location >= -1);
- ``full_step``: one step of the full-batch solver's score and gradient over a round's fixed
  examples (:class:`~dpm4d_torch.training.examples.LinearExamples`, 6000 configurations on a 64 x
  64 x 64 level, a gradient on ``--active`` of them: about 0.03 at a solved round of the default
  training), its backward reading only the windows with a gradient against autograd's plain
  products (``full_step_plain``), taking turns, with the median of the paired ratios.

Prints medians over ``--repeats`` (after one warm-up) and the float64 / float32 ratio. The
parameters are random (timings only); for per-round seconds and peak memory of a real run
see ``OUT/log.jsonl`` of ``python train.py``.
"""

from __future__ import annotations

import argparse
import statistics

import torch

from dpm4d_torch.benchmarks._timing import interleaved_seconds, median_seconds
from dpm4d_torch.features.backbone import HogRGBDBackbone
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.model.skeleton import load_skeleton
from dpm4d_torch.training.examples import LinearExamples, crop_configurations, score_batch
from dpm4d_torch.training.initial_model import initial_mixture
from dpm4d_torch.training.latent import hard_negatives, latent_positives
from dpm4d_torch.training.latent_svm import project_springs_, regularizer
from dpm4d_torch.training.positives import part_boxes


def _model(dtype):
    sk = load_skeleton("dpm10")
    p, t = sk.num_parts, 6
    g = torch.Generator().manual_seed(0)
    anchors0 = torch.randint(-3, 4, (p, t, t, 2), generator=g).double()
    cooc = torch.rand(p, t, t, generator=g) < 0.5
    cooc[:, 0, 0] = True
    filters = 0.05 * torch.randn(p, t, 64, 5, 5, generator=g, dtype=torch.float64).to(dtype)
    return sk, initial_mixture(list(sk.parents), anchors0, cooc, filters, sbin=4, interval=5,
                               groups={"rgb": (0, 32), "depth": (32, 64)}, skeleton=sk)


def _full_step(m, dtype, repeats: int, active: float) -> dict:
    g = torch.Generator().manual_seed(2)
    p, n = m.num_parts, 6000
    level = torch.randn(64, 64, 64, generator=g, dtype=torch.float64).to(dtype)
    root = torch.randint(4, 56, (n, 1, 2), generator=g)
    cells = (root + torch.randint(-4, 5, (n, p, 2), generator=g)).clamp(0, 59)  # parts near their root
    types = torch.zeros(n, p, dtype=torch.int64)
    crops, local = crop_configurations(level, cells, m.filter_size)
    lin = LinearExamples(m, crops, local, types)
    w = torch.randn(n, generator=g, dtype=torch.float64).to(dtype)
    w[torch.rand(n, generator=g) >= active] = 0  # the hinge's zero gradient beyond the margin
    params = [m.filters, m.biases, m.springs]

    def step(active_rows):
        return lambda: torch.autograd.grad((lin.scores(m, active_rows) * w).sum(), params)

    plain, fast = interleaved_seconds([step(False), step(True)], repeats=repeats)
    return {"full_step_plain": statistics.median(plain), "full_step": statistics.median(fast),
            "ratio": statistics.median(a / b for a, b in zip(plain, fast))}


def _bench(dtype, repeats: int, active: float) -> dict:
    sk, m = _model(dtype)
    g = torch.Generator().manual_seed(1)
    p = m.num_parts
    crops = [torch.randn(64, 30, 20, generator=g, dtype=torch.float64).to(dtype) for _ in range(48)]
    pos = torch.stack([torch.randint(0, 16, (p,), generator=g), torch.randint(0, 26, (p,), generator=g)], -1)
    pos = pos[None].expand(48, p, 2).clone()
    types = torch.zeros(48, p, dtype=torch.int64)
    opt = torch.optim.Adam(list(m.parameters()), lr=1e-3)

    def sgd_step():
        opt.zero_grad()
        s = score_batch(m, crops, pos, types)
        loss = regularizer(list(m.parameters())) + torch.relu(1 - s[:16]).sum() + torch.relu(1 + s[16:]).sum()
        loss.backward()
        opt.step()
        project_springs_(m.springs.data)

    bb = HogRGBDBackbone(4)
    rgb = torch.rand(16, 3, 140, 140, generator=g, dtype=torch.float64).to(dtype) * 255
    dep = (1500 + 1000 * torch.rand(16, 1, 140, 140, generator=g, dtype=torch.float64)).to(dtype)
    # a standing figure's part points in the crop (the part box is 20 px, as the default crops)
    pts = torch.tensor([[70, 30], [70, 45], [58, 48], [82, 48], [50, 75], [90, 75], [62, 85], [78, 85], [62, 115],
                        [78, 115]], dtype=torch.float64)[:p]
    lb = part_boxes(pts, 20.0)[None].expand(16, p, 4).to(dtype)
    lt = torch.zeros(16, p, dtype=torch.int64)

    def relabel():
        pyr = feature_pyramid(bb, rgb, dep, interval=5, pad=3)
        win = pyr.scales * 5
        keep = ((win > 20 * 0.3 ** 0.5) & (win < 20 / 0.3 ** 0.5)).nonzero().flatten().tolist()
        levels = pyr.levels[keep[0]: keep[-1] + 1]
        latent_positives(m, levels, pyr.scales[keep[0]: keep[-1] + 1], pyr.padx, pyr.pady, lb, lt)

    nrgb = torch.rand(1, 3, 240, 320, generator=g, dtype=torch.float64).to(dtype) * 255
    ndep = (2000 + 1500 * torch.rand(1, 1, 240, 320, generator=g, dtype=torch.float64)).to(dtype)
    with torch.no_grad():
        m.biases.data += 0.5  # so that some root locations pass -1

    def mine():
        pyr = feature_pyramid(bb, nrgb, ndep, interval=5, pad=3)
        hard_negatives(m, pyr.levels, pyr.scales, pyr.padx, pyr.pady, -1.0, 300)

    return {
        "sgd_step": median_seconds(sgd_step, repeats=repeats),
        "relabel16": median_seconds(relabel, repeats=max(1, repeats // 2)),
        "mine1": median_seconds(mine, repeats=max(1, repeats // 2)),
        **_full_step(m, dtype, repeats, active),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench train", description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", choices=["float32", "float64", "both"], default="both")
    ap.add_argument("--active", type=float, default=0.03,
                    help="share of the full-batch step's examples with a gradient (default 0.03)")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error(f"--repeats: expected a positive integer, got {a.repeats}")
    if not 0.0 <= a.active <= 1.0:
        ap.error(f"--active: expected a share in [0, 1], got {a.active}")
    names = ["float32", "float64"] if a.dtype == "both" else [a.dtype]
    res = {n: _bench(getattr(torch, n), a.repeats, a.active) for n in names}
    print(f"training kernels, median seconds over {a.repeats} repeats ({torch.get_num_threads()} threads)")
    for n in names:
        print(f"  full_step {n}: active rows {res[n].pop('ratio'):.2f}x faster than the plain backward "
              f"(median of paired ratios, {a.active:g} of the examples with a gradient)")
    for k in next(iter(res.values())):
        row = "  ".join(f"{n} {res[n][k]:8.3f} s" for n in names)
        ratio = f"  float64/float32 {res['float64'][k] / res['float32'][k]:.2f}x" if len(names) == 2 else ""
        print(f"  {k:10s} {row}{ratio}")
    return 0
