"""minicrl: a small course on Independent Contrastive RL (self-supervised multi-agent goal reaching)."""
import pathlib

from minicrl.envs import make_env
from minicrl.icrl import Config, evaluate, load, make_train, save

__all__ = ["Config", "evaluate", "load", "make_env", "make_train", "results_file", "save"]


def results_file(name):
    """The path of a committed measurement, benchmarks/results/<name>, in the checkout this
    package was imported from, whatever the working folder (the lessons read them)."""
    return pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "results" / name
