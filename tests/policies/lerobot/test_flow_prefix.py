"""Sharing a flow policy's prefix over particles: tensors as views, transformers caches copied."""

import torch

from tests.policies.lerobot.helpers import vlr
from vls.policies.lerobot.flow import _select


def test_tensors_are_shared_as_views_and_selected_per_observation():
    kv = {0: {"key_states": torch.randn(2, 5, 2, 4), "value_states": torch.randn(2, 5, 2, 4)}}
    kwargs = {"prefix_pad_masks": torch.ones(2, 5, dtype=torch.bool), "past_key_values": kv,
              "state": torch.randn(2, 3)}
    one = _select(kwargs, 1, batch=2)
    assert torch.equal(one["past_key_values"][0]["key_states"][0], kv[0]["key_states"][1])
    prefix = vlr.FlowPrefix(one)
    shared = prefix.for_batch(8)
    assert shared["past_key_values"][0]["key_states"].shape == (8, 5, 2, 4)
    assert shared["past_key_values"][0]["key_states"].stride(0) == 0  # a view, not a copy
    assert prefix.for_batch(8) is shared and prefix.for_batch(1) is one


def test_a_transformers_cache_is_copied_repeated_and_selected():
    from transformers import DynamicCache

    cache = DynamicCache()
    keys, values = torch.randn(2, 2, 5, 4), torch.randn(2, 2, 5, 4)  # [batch, heads, seq, dim]
    cache.update(keys, values, 0)
    one = _select({"past_key_values": cache}, 1, batch=2)["past_key_values"]
    assert one is not cache and torch.equal(one.layers[0].keys[0], keys[1])
    shared = vlr.FlowPrefix({"past_key_values": one}).for_batch(3)["past_key_values"]
    assert shared.layers[0].keys.shape == (3, 2, 5, 4)
    assert one.layers[0].keys.shape == (1, 2, 5, 4)  # the observation's own cache is untouched
