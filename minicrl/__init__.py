"""minicrl: a small course on Independent Contrastive RL (self-supervised multi-agent goal reaching)."""
import pathlib

from minicrl.envs import make_env
from minicrl.icrl import Config, evaluate, load, make_train, save

__all__ = ["Config", "evaluate", "load", "make_env", "make_train", "results_file", "save"]


def results_file(name):
    """The path of a committed measurement, benchmarks/results/<name>, whatever the working
    folder (the lessons read them): in the checkout this package was imported from, or, when
    it was installed from a wheel, the copy the wheel carries (pyproject.toml's package data)."""
    here = pathlib.Path(__file__).resolve().parent
    checkout = here.parent / "benchmarks" / "results" / name
    return checkout if checkout.exists() else here / "results" / name
