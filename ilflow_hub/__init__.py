"""ilflow-hub: imitation learning from observation with IL-flOw.

State-only demos as LeRobot datasets, noise-conditioned normalizing-flow rewards shared
on the Hugging Face Hub, finite-horizon SAC against a pulled reward, Rerun recordings.

Heavy libraries (torch, LeRobot, MuJoCo) are imported inside the modules that need
them, so ``import ilflow_hub`` and ``ilflow --help`` stay fast. The one package that
imports LeRobot when imported is ``ilflow_hub.lerobot_plugin``: importing it is what
registers the ``ilflow_flow`` reward-model type with LeRobot.
"""

__version__ = "0.1.0"
