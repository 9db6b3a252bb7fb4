"""`load_body`: the one way stages get a body model, by name and topology."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Mapping

import torch

from scenemotion.body.base import BodyModel
from scenemotion.config import BodyConfig
from scenemotion.errors import UnknownBodyModelError

TOPOLOGY_NAMES = ("lowres", "full")


def _anny(topology: str, device: torch.device | str, *, phenotype: Mapping[str, float] | None = None,
          data_directory: str | Path | None = None, cache_root: str | Path | None = None) -> BodyModel:
    """The shipped Anny body; another `phenotype` is derived with the `anny` package once and cached."""
    from scenemotion.body.anny_body import AnnyBody, data_path, read_arrays

    arrays = read_arrays(data_path(topology, data_directory))
    if phenotype:
        shipped = dict(json.loads(str(arrays["meta"]))["phenotype"])
        wanted = {**shipped, **{k: float(v) for k, v in phenotype.items()}}
        if wanted != shipped:
            from scenemotion.body.build import phenotype_arrays

            arrays = phenotype_arrays(topology, wanted, cache_root)
    return AnnyBody(arrays, topology, device)


def _smplx(topology: str, device: torch.device | str, **kw: Any) -> BodyModel:
    from scenemotion.body.smplx_adapter import SMPLXBody

    return SMPLXBody(device=device, **kw)


#: body name -> loader(topology, device, **kw)
KNOWN_BODIES: dict[str, Callable[..., BodyModel]] = {"anny": _anny, "smplx": _smplx}


def load_body(name: str = "anny", topology: str = "lowres", device: torch.device | str = "cpu",
              **kw: Any) -> BodyModel:
    """A body model by name: "anny" (kw: `phenotype`, `data_directory`, `cache_root`) or "smplx"
    (kw: `model_path`, `gender`, `betas`, `num_betas`, `mean_hands`).

    `topology` is "lowres" for training, scoring and optimisation or "full" for export; SMPL-X has
    one mesh and takes either.
    """
    if name not in KNOWN_BODIES:
        raise UnknownBodyModelError("model", name, tuple(KNOWN_BODIES))
    if topology not in TOPOLOGY_NAMES:
        raise UnknownBodyModelError("topology", topology, TOPOLOGY_NAMES)
    return KNOWN_BODIES[name](topology, device, **kw)


def body_from_config(config: BodyConfig, *, export: bool = False, device: torch.device | str = "cpu") -> BodyModel:
    """The body a `BodyConfig` describes: its `topology`, or its `export_topology` when `export`."""
    topology = config.export_topology if export else config.topology
    if config.name == "smplx":
        return load_body("smplx", topology, device, model_path=config.smplx_model_path, gender=config.smplx_gender)
    kw: dict[str, Any] = {"phenotype": config.phenotype()} if config.name == "anny" else {}
    return load_body(config.name, topology, device, **kw)
