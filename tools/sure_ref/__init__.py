"""SURE reference model (PyTorch): configs, model, reparameterization, E-LoFTR weights.

`from sure_ref import build_model, tiny` works; the model module is imported lazily so that
`python -m sure_ref.model --report` runs cleanly.
"""

from .config import SureConfig, get_config, paper, tiny

_LAZY = {"SureModel", "build_model", "count_parameters", "measure_macs"}

__all__ = ["SureConfig", "get_config", "paper", "tiny", *sorted(_LAZY)]


def __getattr__(name):
    if name in _LAZY:
        from . import model

        return getattr(model, name)
    raise AttributeError(name)
