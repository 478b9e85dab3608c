"""Base-policy checkpoints: `model.safetensors` + `config.json`, checked on load.

config.json: {"format": "vls-policy", "version": 1, "train": TrainConfig, "normalizer": {...},
"step": int, "weights_sha256": hex, "tasks": [...]}. Loading refuses a missing file, a different
format or version, a weights file whose hash does not match, or weights whose tensor names or
shapes do not fit the network the config describes — each with a clear CheckpointError.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from safetensors.torch import load_file, save_file

from vls.policies import DiffusionPolicy, FlowMatchingPolicy, make_scheduler
from vls.policies.networks import TemporalConvDenoiser
from vls.training.config import TrainConfig, TrainConfigError
from vls.training.data import Normalizer

FORMAT, VERSION = "vls-policy", 1


class CheckpointError(ValueError):
    pass


def build_network(cfg: TrainConfig) -> TemporalConvDenoiser:
    return TemporalConvDenoiser(cfg.action_dim, cond_dim=cfg.cond_dim,
                                channels=cfg.channels, emb_dim=cfg.emb_dim, kernel=cfg.kernel,
                                obs_hidden=cfg.obs_hidden,
                                time_scale=1000.0 if cfg.policy == "flow" else 1.0)


def build_policy(cfg: TrainConfig, net: TemporalConvDenoiser
                 ) -> DiffusionPolicy | FlowMatchingPolicy:
    """The sampler a user of this policy runs (the `DenoisingPolicy` the steering engine drives)."""
    if cfg.policy == "flow":
        return FlowMatchingPolicy(net, cfg.num_steps, cfg.horizon, cfg.action_dim, eta=cfg.eta)
    sched = make_scheduler(cfg.sampler, cfg.num_train_timesteps,
                           timestep_spacing=cfg.timestep_spacing)
    eta = cfg.eta if cfg.sampler == "ddim" else 0.0
    # vls trains and samples with trailing spacing, from the top noise level; a checkpoint that
    # records another (a LeRobot policy, leading) is sampled as its own sampler samples it
    return DiffusionPolicy(net, sched, cfg.num_steps, cfg.horizon, cfg.action_dim, eta=eta,
                           strict_start=cfg.timestep_spacing == "trailing")


@dataclass
class Checkpoint:
    config: TrainConfig
    normalizer: Normalizer
    network: TemporalConvDenoiser
    step: int
    tasks: list[str]

    def policy(self) -> DiffusionPolicy | FlowMatchingPolicy:
        return build_policy(self.config, self.network)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save(out: str | Path, cfg: TrainConfig, normalizer: Normalizer,
         net: TemporalConvDenoiser, step: int, tasks: list[str]) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = out / "model.safetensors"
    tmp = out / "model.safetensors.tmp"
    save_file({k: v.detach().contiguous() for k, v in net.state_dict().items()}, str(tmp))
    tmp.replace(weights)
    meta = {"format": FORMAT, "version": VERSION, "train": cfg.to_dict(),
            "normalizer": normalizer.to_dict(), "step": step, "tasks": tasks,
            "weights_sha256": _sha256(weights)}
    (out / "config.json").write_text(json.dumps(meta, indent=2))
    return out


BUNDLED = Path(__file__).resolve().parent.parent / "checkpoints"


def bundled_names() -> list[str]:
    """Names of the checkpoints shipped with the package (`src/vls/checkpoints/<name>/`)."""
    if not BUNDLED.is_dir():
        return []
    return sorted(p.name for p in BUNDLED.iterdir() if (p / "config.json").is_file()
                  and f'"format": "{FORMAT}"' in (p / "config.json").read_text())


def resolve(name_or_path: str | Path) -> Path:
    """A checkpoint folder: an existing path, else a bundled checkpoint's name."""
    path = Path(name_or_path)
    if path.exists():
        return path
    if (BUNDLED / str(name_or_path) / "config.json").is_file():
        return BUNDLED / str(name_or_path)
    raise CheckpointError(f"{name_or_path}: no such checkpoint folder or bundled policy; "
                          f"bundled: {', '.join(bundled_names()) or 'none'}")


def load(name_or_path: str | Path) -> Checkpoint:
    """Load a checkpoint folder or a bundled policy by name (`metaworld-push-diffusion`)."""
    path = resolve(name_or_path)
    cfg_file, weights = path / "config.json", path / "model.safetensors"
    for f in (cfg_file, weights):
        if not f.is_file():
            raise CheckpointError(f"{path}: missing {f.name}: not a vls policy checkpoint")
    try:
        meta = json.loads(cfg_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{cfg_file}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{cfg_file}: not a {FORMAT} checkpoint")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{cfg_file}: checkpoint version {meta.get('version')!r}, this vls "
                              f"reads version {VERSION}")
    if _sha256(weights) != meta.get("weights_sha256"):
        raise CheckpointError(f"{weights}: contents do not match the hash in config.json "
                              "(corrupt or replaced)")
    try:
        cfg = TrainConfig.from_dict(meta["train"])
        normalizer = Normalizer.from_dict(meta["normalizer"])
    except (KeyError, TypeError, TrainConfigError) as e:
        raise CheckpointError(f"{cfg_file}: incompatible config ({e})") from None
    net = build_network(cfg)
    try:
        state = load_file(str(weights))
        net.load_state_dict(state, strict=True)
    except (RuntimeError, OSError, ValueError) as e:
        raise CheckpointError(f"{weights}: weights do not fit the config ({e})") from None
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return Checkpoint(cfg, normalizer, net, int(meta.get("step", 0)), list(meta.get("tasks", [])))
