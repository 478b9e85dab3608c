import dataclasses

import pytest

from vls.steering import PRESETS, ConfigError, SteeringConfig, preset


def test_unknown_key_is_an_error():
    with pytest.raises(ConfigError, match="unknown steering option"):
        SteeringConfig.from_dict({"particles": 4, "n_particles": 8})
    with pytest.raises(TypeError):
        SteeringConfig(chunk_size=3)  # the dataclass itself refuses too
    with pytest.raises(ConfigError, match="unknown"):
        preset("vls", guidance=2.0)


@pytest.mark.parametrize("change", [
    {"particles": 0}, {"particles": 2.5}, {"guidance_scale": -1.0},
    {"guidance_scale": float("nan")}, {"guidance_window": (0.5, 0.2)},
    {"repulsion_window": (0.0, 1.5)}, {"mcmc_steps": 0}, {"fk_potential": "mean"},
    {"fk_ess_threshold": 1.5}, {"fk_interval": -1}, {"grad_norm": "l2"}, {"grad_clip": 0.0},
    {"selection": "argmax"}, {"gradient_target": "noisy", "backprop_denoiser": True},
    {"fk_interval": 0, "fk_ess_threshold": 0.0}, {"particles": True}, {"nonfinite": "ignore"},
])
def test_out_of_range_values_are_errors(change):
    with pytest.raises(ConfigError):
        SteeringConfig().replace(**change)


def test_from_dict_round_trip_and_lists():
    cfg = SteeringConfig.from_dict({"guidance_window": [0.2, 0.8], "particles": 16})
    assert cfg.guidance_window == (0.2, 0.8)
    assert SteeringConfig.from_dict(cfg.to_dict()) == cfg


def test_presets_remove_exactly_one_component():
    vls = PRESETS["vls"]
    assert vls.particles == 10 and vls.fk and vls.fk_potential == "current"
    assert vls.mcmc_for("diffusion-epsilon") == 4 and vls.mcmc_for("flow-pi0") == 1

    def diff(name):
        a, b = dataclasses.asdict(vls), dataclasses.asdict(PRESETS[name])
        return {k for k in a if a[k] != b[k]}

    assert diff("no-grad") == {"guidance_scale"}
    assert diff("no-fk") == {"fk"}
    assert diff("no-rbf") == {"repulsion_scale"}
    base = PRESETS["base"]
    assert (base.particles, base.guidance_scale, base.fk, base.repulsion_scale) == (1, 0, False, 0)
    assert base.mcmc_for("diffusion-epsilon") == 1
    with pytest.raises(ConfigError, match="unknown steering preset"):
        preset("full")
