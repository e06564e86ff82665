"""sparsedff: sparse-view distilled feature fields for one-shot dexterous manipulation.

An implementation of SparseDFF (Wang et al., ICLR 2024). The data flow runs one way:
scene → features → field → hand optimisation → execution → report.

Importing the package selects MuJoCo's headless EGL renderer (``MUJOCO_GL=egl``) unless the
environment already chose a backend, because MuJoCo fixes its GL backend at first import.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
