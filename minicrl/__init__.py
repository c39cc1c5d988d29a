"""minicrl: a small course on Independent Contrastive RL (self-supervised multi-agent goal reaching)."""
from minicrl.envs import make_env
from minicrl.icrl import Config, evaluate, load, make_train, save

__all__ = ["Config", "evaluate", "load", "make_env", "make_train", "save"]
