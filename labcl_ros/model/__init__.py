"""The LaB-CL network, its backbones and checkpoint files."""

from labcl_ros.model.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from labcl_ros.model.network import LaBCLNet, ModelConfig

__all__ = ["Checkpoint", "CheckpointError", "LaBCLNet", "ModelConfig", "load_checkpoint", "save_checkpoint"]
