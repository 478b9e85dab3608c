"""Tiny randomly initialised LeRobot policies, built offline (no hub), and their processors.

Importing this module skips the importing test module, with the reason, when lerobot is not
installed in a supported version (CI installs it in .venv-lerobot: `make lerobot`).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

try:
    import vls.policies.lerobot as vlr
    import vls.steering.lerobot as vsl
except ImportError as e:
    if type(e).__name__ != "LeRobotUnavailable":
        raise
    pytest.skip(f"lerobot not available: {e}", allow_module_level=True)

from lerobot.configs.types import FeatureType, PolicyFeature

__all__ = [
    "ACTION_STATS",
    "TARGET",
    "diffusion_policy",
    "flow_rollout",
    "mean_final_reward",
    "reach",
    "smolvla_policy",
    "tiny_vlm",
    "vlr",
    "vsl",
]

# real action units far from the normalised [-1, 1]: the reward tests see the difference
ACTION_STATS = {"min": torch.tensor([-2.0, 0.0, 5.0]), "max": torch.tensor([2.0, 1.0, 6.0]),
                "mean": torch.tensor([0.0, 0.5, 5.5]), "std": torch.tensor([1.0, 0.25, 0.5])}
TARGET = torch.tensor([1.0, 0.75, 6.0])  # real units: the stats' mean is [0, 0.5, 5.5]


def reach(actions):
    """The flow policies' test reward: exp(-mean squared distance to TARGET / 4) over the chunk,
    [B]: in (0, 1]."""
    return torch.exp(-(actions - TARGET).pow(2).sum(-1).mean(-1) / 4.0)


def diffusion_policy(scheduler: str = "DDIM", steps: int = 8, seed: int = 0):
    """A state-only DiffusionPolicy (0.19M parameters): n_obs_steps 2, horizon 16, 8 executed."""
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                        "observation.environment_state": PolicyFeature(FeatureType.ENV, (6,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        horizon=16, n_obs_steps=2, n_action_steps=8, down_dims=(32, 64),
        diffusion_step_embed_dim=32, kernel_size=3, n_groups=8, num_inference_steps=steps,
        num_train_timesteps=100, noise_scheduler_type=scheduler, device="cpu")
    torch.manual_seed(seed)
    policy = DiffusionPolicy(cfg).eval()
    stats = {"observation.state": {"min": -torch.ones(4), "max": torch.ones(4)},
             "observation.environment_state": {"min": -torch.ones(6), "max": torch.ones(6)},
             "action": ACTION_STATS}
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    return policy, pre, post


def diffusion_observation(seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"observation.state": torch.randn(1, 4, generator=g),
            "observation.environment_state": torch.randn(1, 6, generator=g)}


def tiny_vlm(directory: Path) -> Path:
    """A SmolVLM config, tokenizer and processor on local disk (a word-level toy vocabulary)."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import (
        PreTrainedTokenizerFast,
        SmolVLMConfig,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    directory.mkdir(parents=True, exist_ok=True)
    special = ["<pad>", "<unk>", "<|im_start|>", "<end_of_utterance>",
               "<fake_token_around_image>", "<global-img>", "<image>"]
    words = ["pick", "up", "the", "red", "cube", "open", "drawer", "push", "button"]
    vocab = {t: i for i, t in enumerate(special + words)}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=tok, unk_token="<unk>", pad_token="<pad>", bos_token="<|im_start|>",
        eos_token="<end_of_utterance>",
        extra_special_tokens={"fake_image_token": "<fake_token_around_image>",
                              "global_image_token": "<global-img>", "image_token": "<image>",
                              "end_of_utterance_token": "<end_of_utterance>"})
    images = SmolVLMImageProcessor(do_resize=False, do_image_splitting=False,
                                   size={"longest_edge": 32}, max_image_size={"longest_edge": 32})
    SmolVLMProcessor(image_processor=images, tokenizer=tokenizer,
                     video_processor=SmolVLMVideoProcessor(), image_seq_len=4
                     ).save_pretrained(directory)
    SmolVLMConfig(
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                       "num_attention_heads": 2, "image_size": 32, "patch_size": 8},
        text_config={"model_type": "llama", "hidden_size": 64, "intermediate_size": 128,
                     "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2,
                     "head_dim": 16, "vocab_size": len(vocab), "max_position_embeddings": 256},
        scale_factor=2, image_token_id=vocab["<image>"]).save_pretrained(directory)
    return directory


def smolvla_policy(vlm_dir: Path, steps: int = 5, seed: int = 0):
    """SmolVLA over the tiny VLM (0.2M parameters): chunk 8, 4 executed, actions padded 3 -> 8."""
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

    cfg = SmolVLAConfig(
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        vlm_model_name=str(vlm_dir), load_vlm_weights=False, num_vlm_layers=2,
        resize_imgs_with_padding=(32, 32), chunk_size=8, n_action_steps=4, max_state_dim=8,
        max_action_dim=8, num_steps=steps, tokenizer_max_length=12, device="cpu")
    torch.manual_seed(seed)
    policy = SmolVLAPolicy(cfg).eval()
    stats = {"observation.state": {"mean": torch.zeros(4), "std": torch.ones(4)},
             "action": ACTION_STATS}
    pre, post = make_smolvla_pre_post_processors(cfg, dataset_stats=stats)
    return policy, pre, post


def smolvla_observation(seed: int, batch: int = 1) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"observation.state": torch.randn(batch, 4, generator=g),
            "observation.images.top": torch.rand(batch, 3, 32, 32, generator=g),
            "task": ["pick up the red cube"] * batch}


def flow_rollout(policy, pre, post, steps=9, seed=3):
    """`steps` actions of a flow policy (SmolVLA, PI0, PI05) through LeRobot's `select_action`
    and its processors, after `reset()` and `torch.manual_seed(seed)`: `[steps, 1, A]`."""
    policy.reset()
    torch.manual_seed(seed)
    return torch.stack([post(policy.select_action(pre(smolvla_observation(k))))
                        for k in range(steps)])


def mean_final_reward(policy, pre, post, config, reward, observation, seeds=range(3), eta=0.0):
    """Mean reward of the final particles over `seeds`, steering attached with `config`;
    `observation(seed)` builds each episode's raw observation."""
    steering = vsl.attach(policy, reward, config, postprocessor=post, eta=eta)
    rewards = []
    with steering:
        for s in seeds:
            policy.reset()
            torch.manual_seed(s)
            policy.select_action(pre(observation(s)))
            rewards.append(steering.last_results[0].rewards.mean())
    return torch.stack(rewards).mean().item()


PI_WIDTH = 64  # the tiny Gemma's width (the VLM's and the action expert's)


def pi_policy(kind: str, tokenizer_dir: Path, steps: int = 5, seed: int = 0):
    """PI0 or PI05 (`kind` "pi0" | "pi05") at toy sizes (50M parameters, nearly all of them
    PaliGemma's 257k-token embedding): chunk 8, 4 executed, actions padded 3 -> 8.

    LeRobot builds these models from fixed variants only (Gemma 300M / 2B, SigLIP so400m: about
    3B parameters, too large for these tests), so while the policy is built its variant table
    returns a 2-layer Gemma of width 64 and the PaliGemma it builds gets a 1-layer SigLIP of
    width 32. Only sizes change; every module and code path is LeRobot's own."""
    if kind == "pi0":
        import lerobot.policies.pi0.modeling_pi0 as modeling
        from lerobot.policies.pi0.configuration_pi0 import PI0Config as Config
        from lerobot.policies.pi0.processor_pi0 import make_pi0_pre_post_processors as make
        policy_class = modeling.PI0Policy
    elif kind == "pi05":
        import lerobot.policies.pi05.modeling_pi05 as modeling
        from lerobot.policies.pi05.configuration_pi05 import PI05Config as Config
        from lerobot.policies.pi05.processor_pi05 import make_pi05_pre_post_processors as make
        policy_class = modeling.PI05Policy
    else:
        raise ValueError(kind)
    build_paligemma = modeling.PaliGemmaForConditionalGenerationWithPiGemma

    def tiny_gemma(variant: str):
        return modeling.GemmaConfig(width=PI_WIDTH, depth=2, mlp_dim=128, num_heads=2,
                                    num_kv_heads=1, head_dim=16)

    def tiny_paligemma(config):
        v = config.vision_config  # LeRobot has just set SigLIP so400m's sizes here
        v.hidden_size, v.intermediate_size, v.num_hidden_layers = 32, 64, 1
        v.num_attention_heads, v.patch_size, v.projection_dim = 2, 8, PI_WIDTH
        return build_paligemma(config=config)

    cfg = Config(
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        chunk_size=8, n_action_steps=4, max_state_dim=8, max_action_dim=8,
        num_inference_steps=steps, image_resolution=(32, 32), tokenizer_max_length=12,
        text_tokenizer_name=str(tokenizer_dir), device="cpu")
    variants = modeling.get_gemma_config
    modeling.get_gemma_config = tiny_gemma
    modeling.PaliGemmaForConditionalGenerationWithPiGemma = tiny_paligemma
    try:
        torch.manual_seed(seed)
        policy = policy_class(cfg).eval()
    finally:
        modeling.get_gemma_config = variants
        modeling.PaliGemmaForConditionalGenerationWithPiGemma = build_paligemma
    quantiles = {"q01": ACTION_STATS["min"], "q99": ACTION_STATS["max"]}  # PI05: quantiles
    stats = {"observation.state": {"mean": torch.zeros(4), "std": torch.ones(4),
                                   "q01": -torch.ones(4), "q99": torch.ones(4)},
             "action": {**ACTION_STATS, **quantiles}}
    pre, post = make(cfg, dataset_stats=stats)
    return policy, pre, post
