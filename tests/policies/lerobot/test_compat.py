"""The supported-version check, and the venv's torch kept by installing vls into it."""

import importlib.metadata

import pytest

from tests.policies.lerobot.helpers import vlr


@pytest.mark.parametrize("version", ["0.7.1", "0.7.2", "0.7.9rc1"])
def test_supported_versions_pass(version):
    assert vlr.check_version(version) == version


@pytest.mark.parametrize("version", ["0.4.4", "0.6.1", "0.7.0", "0.8.0", "1.0.0"])
def test_unsupported_versions_raise_a_clear_import_error(version):
    with pytest.raises(vlr.LeRobotUnavailable, match=r"not supported .*>=0\.7\.1,<0\.8.*tested: "
                                                      r"0\.7\.1"):
        vlr.check_version(version)
    assert issubclass(vlr.LeRobotUnavailable, ImportError)


def test_the_installed_version_is_a_tested_one():
    assert vlr.__version_lerobot__ in vlr.TESTED


def test_installing_vls_kept_the_torch_lerobot_chose():
    # make lerobot installs lerobot first (it picks torch 2.14), then vls into the same venv:
    # vls declares a range, so pip keeps that torch instead of moving it to .venv's 2.13.0
    from packaging.requirements import Requirement

    torch_version = importlib.metadata.version("torch")
    assert not torch_version.startswith("2.13."), torch_version
    spec = next(Requirement(r) for r in importlib.metadata.requires("vls")
                if Requirement(r).name == "torch")
    assert spec.specifier.contains(torch_version.split("+")[0]), (spec, torch_version)


def test_lerobots_policies_import_after_the_package():
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: F401
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy  # noqa: F401
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy  # noqa: F401
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: F401
