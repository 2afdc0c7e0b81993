"""``python -m dpm4d_torch.data.synthetic``: the generator's command line (:func:`main`)."""

import sys

from dpm4d_torch.data.synthetic import main

raise SystemExit(main(sys.argv[1:]))
