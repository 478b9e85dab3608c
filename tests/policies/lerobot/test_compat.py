"""The supported-version check and the import frictions handled at import."""

import pytest

from tests.policies.lerobot.helpers import vlr
from vls.policies.lerobot import _compat


@pytest.mark.parametrize("version", ["0.4.4", "0.5.0", "0.6.1", "0.6.9rc1"])
def test_supported_versions_pass(version):
    assert vlr.check_version(version) == version


@pytest.mark.parametrize("version", ["0.3.3", "0.4.3", "0.7.0", "1.0.0"])
def test_unsupported_versions_raise_a_clear_import_error(version):
    with pytest.raises(vlr.LeRobotUnavailable, match=r"not supported .*>=0\.4\.4,<0\.7"):
        vlr.check_version(version)
    assert issubclass(vlr.LeRobotUnavailable, ImportError)


def test_the_installed_version_is_a_tested_one():
    assert vlr.__version_lerobot__ in vlr.TESTED


def test_transformers_and_lerobots_policies_import_after_the_package():
    # torchvision (CUDA build, CPU torch here) and GR00T (transformers 5) would break these
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: F401
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: F401
    from transformers import AutoProcessor  # noqa: F401

    assert _compat.ensure_torchvision_importable() is False  # idempotent
