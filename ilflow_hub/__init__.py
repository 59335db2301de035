"""ilflow-hub: imitation learning from observation with IL-flOw.

State-only demos as LeRobot datasets, noise-conditioned normalizing-flow rewards shared
on the Hugging Face Hub, finite-horizon SAC against a pulled reward, Rerun recordings.

Heavy libraries (torch, LeRobot, MuJoCo) are imported inside the modules that need
them, so ``import ilflow_hub`` and ``ilflow --help`` stay fast.
"""

__version__ = "0.1.0"
