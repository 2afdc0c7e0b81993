"""Synthetic Kinect-like RGB-D people in CAD-60 layout.

A person is the polisphere body of :mod:`dpm4d_torch.kinematics.polisphere` (paper §2.4)
posed by the project's kinematic body model (:class:`dpm4d_torch.kinematics.body.BodyModel`,
DH limbs, paper §2.5, eqs. 7-8) along smooth joint-angle trajectories (sums of sinusoids per
degree of freedom, clipped to the body's joint limits; one activity per video), with a
per-subject height, limb proportions, build and clothes (shirt / trousers colours and a
surface texture, skin for the head, hands and bare forearms, hair). The person stands on the
floor of a room (floor, back wall, optional side wall, ceiling, furniture boxes that may
occlude the legs), 2-4 m from a static camera and wholly in view. Colour is Lambert +
ambient shading of the textured surfaces; depth is a Kinect v1 model:

* disparity ``d = f b / z`` (``f = 580`` px of the 640x480 IR camera, baseline ``b = 75``
  mm) with Gaussian noise ``sigma_d = 0.05`` px, quantised to 1/8 px: ``sigma_z ≈ 1.42e-6
  z^2`` mm (12.8 mm at 3 m); the result is rounded to whole millimetres (uint16 PNG);
* the projector's shadow: a point is lost where a nearer surface, seen to its right in the
  image, blocks the projector ray (projector ``b`` to the right of the IR camera);
* readings lost along depth edges (neighbours more than ``edge_jump_mm`` apart, each with
  probability ``edge_drop``), at random (``random_drop``) and outside [``min_mm``, ``max_mm``];
* zero bands along the top and right edges (``border_px``), as CAD-60's registered depth has.

The colour image gets a slight Gaussian blur (``rgb_blur``) and Gaussian sensor noise
(``rgb_noise``, 8-bit levels).

All constants live in ``configs/data/synthetic.yaml`` (``generator``). The room is rendered
once per video (static camera) and the person per frame; the two are composited by depth.
Labels: ``joints_3d`` from the body model (the depth camera's frame, y down), confidences 1,
orientations of the 11 CAD-60 oriented joints from the body model's frames
(``BodyModel.joint_orientations``: torso / head / DH frames 1 and 2), the true foreground mask
= depth-image pixels where the person is the nearest surface (before sensor dropout).

Output (through :class:`dpm4d_torch.data.cad60.CAD60Writer`)::

    OUT/camera.json                      the rig (registered by default)
    OUT/dataK/activityLabel.txt, <id>.txt, <id>/RGB_n.png, Depth_n.png, Mask_n.png
    OUT/negatives/RGB_n.png, Depth_n.png empty scenes (no person), n = 1..E
    OUT/synthetic.json                   manifest of the parameters (written last)

Command line::

    python -m dpm4d_torch.data.synthetic OUT --subjects S --videos V --frames N --seed K \
        [--empty E] [--unregistered]

The package's modules: :mod:`.config` (settings, seeded random streams), :mod:`.subjects`
(subjects and the rig), :mod:`.room`, :mod:`.motion`, :mod:`.kinect` (the depth model),
:mod:`.appearance`, :mod:`.videos` and :mod:`.datasets` (generation, manifest, reuse).

"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from dpm4d_torch.data.synthetic.config import (  # noqa: F401  (the names callers and tests import from here)
    _bern,
    _CONFIG,
    _config,
    _gen,
    load_generator_config,
    _pick,
    _rng,
    _seed,
    _threads,
    _u,
)
from dpm4d_torch.data.synthetic.subjects import (  # noqa: F401
    _cam_from_room,
    make_rig,
    make_subject,
    _scaled_spec,
    SyntheticSubject,
)
from dpm4d_torch.data.synthetic.room import (  # noqa: F401
    _hash2,
    make_room,
    _rays,
    render_room,
    Room,
    _value_noise,
)
from dpm4d_torch.data.synthetic.motion import (  # noqa: F401
    activity_motion,
    _pose_in_room,
    _rot_x,
    _rot_y,
    _transform,
)
from dpm4d_torch.data.synthetic.kinect import (  # noqa: F401
    kinect_depth,
    _kinect_depth,
    _kinect_kwargs,
)
from dpm4d_torch.data.synthetic.appearance import (  # noqa: F401
    _person_albedo,
    _SHIRT_PARTS,
    _SHOE_PARTS,
    _SKIN_PARTS,
    _TROUSER_PARTS,
)
from dpm4d_torch.data.synthetic.videos import (  # noqa: F401
    _CHUNK,
    _fits,
    generate_video,
    _generate_video,
    _Plan,
    _plan_video,
    _refit_room,
    _render_chunk,
    SyntheticVideo,
    _torso_spheres,
    _with_seat,
)
from dpm4d_torch.data.synthetic.datasets import (  # noqa: F401
    _check_count,
    check_dataset_root,
    _differences,
    empty_rooms,
    ensure_dataset,
    _foreign,
    _generate,
    generate_dataset,
    _GENERATOR,
    _LAYOUT,
    _listing,
    MANIFEST,
    _params,
    _read_manifest,
    _VERSION,
    _video_id,
)


__all__ = [
    "MANIFEST",
    "load_generator_config",
    "SyntheticSubject",
    "Room",
    "make_subject",
    "make_room",
    "make_rig",
    "activity_motion",
    "render_room",
    "kinect_depth",
    "SyntheticVideo",
    "generate_video",
    "generate_dataset",
    "ensure_dataset",
    "check_dataset_root",
    "main",
]

logger = logging.getLogger(__name__)


def main(argv: list[str] | None = None) -> int:
    """``python -m dpm4d_torch.data.synthetic OUT --subjects S --videos V --frames N --seed K [--empty E] [--unregistered]``."""
    p = argparse.ArgumentParser(
        prog="python -m dpm4d_torch.data.synthetic",
        description="Generate synthetic Kinect-like RGB-D people (polisphere bodies posed by the DH body model, "
                    "in furnished rooms, with Kinect v1 depth noise) in CAD-60 layout, with joint labels and masks "
                    "(also dpm4d-synth). A folder already holding the same data set is left as it is.")
    p.add_argument("out", help="output folder (CAD-60 layout)")
    p.add_argument("--subjects", type=int, default=4, help="subjects data1..dataS (default 4)")
    p.add_argument("--videos", type=int, default=2, help="videos per subject (default 2)")
    p.add_argument("--frames", type=int, default=25, help="frames per video (default 25)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed, the same data set")
    p.add_argument("--empty", type=int, default=0, help="empty scenes written to OUT/negatives")
    p.add_argument("--unregistered", action="store_true", help="offset depth camera (rig in camera.json)")
    p.add_argument("--config", default=None, help="YAML with a generator block, optionally polisphere (default configs/data/synthetic.yaml)")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    if not a.quiet:  # the per-video progress lines of the library's logger, as plain lines
        logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    cfg = load_generator_config(a.config)
    t0 = time.perf_counter()
    ensure_dataset(a.out, a.subjects, a.videos, a.frames, a.seed, a.empty, a.unregistered, cfg, progress=not a.quiet)
    if not a.quiet:
        n = a.subjects * a.videos * a.frames + a.empty
        print(f"{a.out}: {n} frames in {time.perf_counter() - t0:.1f} s")
    return 0


# run as a file; python -m dpm4d_torch.data.synthetic runs __main__.py
if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
