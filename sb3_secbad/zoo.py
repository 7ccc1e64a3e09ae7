"""The zoo entries (``zoo_configs/<algo>.yml``): every algorithm's hyperparameters per env.

They ship with the package (``sb3_secbad/zoo_configs/``; the checkout's ``zoo_configs`` is a link
to that folder), so ``train.py``, ``evaluate.py`` and the experiment grid find them from an
installed package as from the checkout.
"""

import pathlib
from typing import Any, Dict, List

import yaml

#: the folder of the zoo entries
ZOO_CONFIGS = pathlib.Path(__file__).resolve().parent / "zoo_configs"


def zoo_config(algo: str) -> pathlib.Path:
    """The zoo file of ``algo`` (it may not exist: rl-zoo3's own algorithms need none of ours)."""
    return ZOO_CONFIGS / f"{algo}.yml"


def zoo_algorithms() -> List[str]:
    """The algorithms that have a zoo file."""
    return sorted(path.stem for path in ZOO_CONFIGS.glob("*.yml"))


def zoo_entries(algo: str) -> Dict[str, Any]:
    """The entries of ``algo``'s zoo file by env id (empty where it has no file). rl-zoo3's own
    loader, so tags such as ``!!float`` and Python objects read as rl-zoo3 reads them."""
    path = zoo_config(algo)
    if not path.is_file():
        return {}
    return yaml.load(path.read_text(), Loader=yaml.UnsafeLoader) or {}
