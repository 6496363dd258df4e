"""`--policy.init_from`: a SmolVLA built and saved by LeRobot's own code (toy size, random weights, offline), loaded
into SmolMem. With memory and world model off SmolMem is that SmolVLA: the same actions for the same observation
and noise, the same loss for the same draw; with memory on the gate starts closed, so nothing changes either."""

import json

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE

from smolmem.errors import SmolMemError
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.modeling_smolmem import SmolMemPolicy

CAMERAS = ("observation.images.camera1", "observation.images.camera2")
STATE, ACTION, CHUNK = 6, 6, 10


def features(size: int = 512) -> tuple[dict, dict]:
    inputs = {k: PolicyFeature(FeatureType.VISUAL, (3, size, size)) for k in CAMERAS}
    inputs[OBS_STATE] = PolicyFeature(FeatureType.STATE, (STATE,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION,))}


def save_toy_vlm(folder) -> None:
    """A SmolVLM2 of SmolVLA's layout at toy width: SigLIP at 512 px, 16-px patches, pixel shuffle 4 -> 64 tokens;
    SmolLM2's real tokenizer with SmolVLM's image tokens, as `AutoProcessor` reads them."""
    from transformers import AutoTokenizer, SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor
    from transformers.models.smolvlm.video_processing_smolvlm import SmolVLMVideoProcessor

    from smolmem.policy.nano_parts import load_smollm2_tokenizer

    SmolVLMConfig(vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                                 "num_attention_heads": 2, "image_size": 512, "patch_size": 16},
                  text_config={"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 4,
                               "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 16,
                               "vocab_size": 49280},
                  scale_factor=4).save_pretrained(folder)
    load_smollm2_tokenizer().save_pretrained(folder)
    special = {"fake_image_token": "<fake_token_around_image>", "global_image_token": "<global-img>",
               "image_token": "<image>"}
    tokenizer = AutoTokenizer.from_pretrained(folder, extra_special_tokens=special)
    SmolVLMProcessor(image_processor=SmolVLMImageProcessor(), tokenizer=tokenizer,
                     video_processor=SmolVLMVideoProcessor()).save_pretrained(folder)


@pytest.fixture(scope="module")
def smolvla(tmp_path_factory):
    """LeRobot's SmolVLAPolicy (2 of 4 VLM layers kept, interleaved expert), saved as lerobot-train saves it."""
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    root = tmp_path_factory.mktemp("smolvla")
    save_toy_vlm(root / "vlm")
    inputs, outputs = features()
    cfg = SmolVLAConfig(vlm_model_name=str(root / "vlm"), load_vlm_weights=False, num_vlm_layers=2,
                        chunk_size=CHUNK, n_action_steps=CHUNK, device="cpu", push_to_hub=False,
                        input_features=inputs, output_features=outputs)
    torch.manual_seed(0)
    policy = SmolVLAPolicy(cfg).eval()
    with torch.no_grad():  # random but not the initialisation's zeros: every projection must carry over
        for p in policy.model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    policy.save_pretrained(root / "pretrained_model")
    return policy, root / "pretrained_model"


def smolmem_config(source, **kw) -> SmolMemConfig:
    inputs, outputs = features()
    kw = {"use_memory": False, "use_world_model": False, **kw}
    return SmolMemConfig(init_from=str(source), chunk_size=CHUNK, n_action_steps=CHUNK, device="cpu",
                         push_to_hub=False, input_features=inputs, output_features=outputs, memory_dim=32,
                         memory_heads=2, **kw)


def batch(b: int = 2, words: int = 7, with_actions: bool = False) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    out = {k: torch.rand(b, 3, 480, 640, generator=g) for k in CAMERAS}  # SmolVLA pads 4:3 to a square
    out[OBS_STATE] = torch.randn(b, STATE, generator=g)
    out[OBS_LANGUAGE_TOKENS] = torch.randint(3, 49000, (b, words), generator=g)
    mask = torch.ones(b, words, dtype=torch.bool)
    mask[0, -2:] = False  # a shorter instruction, padded on the right as SmolVLA's tokenizer step pads it
    out[OBS_LANGUAGE_ATTENTION_MASK] = mask
    if with_actions:
        out["action"] = torch.randn(b, CHUNK, ACTION, generator=g)
        out["action_is_pad"] = torch.zeros(b, CHUNK, dtype=torch.bool)
    return out


def test_with_memory_off_smolmem_is_the_smolvla_it_started_from(smolvla):
    reference, path = smolvla
    policy = SmolMemPolicy(smolmem_config(path)).eval()
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(2))
    expected = reference.predict_action_chunk(batch(), noise=noise.clone())
    got = policy.predict_action_chunk(batch(), noise=noise.clone())
    assert got.shape == expected.shape == (2, CHUNK, ACTION)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-4)
    assert policy.config.vlm_model_name == reference.config.vlm_model_name  # SmolVLA's tokenizer, for its processor


def test_cameras_named_as_smolvlas_take_its_order(smolvla):
    """The prefix order is the camera order SmolVLA's pretraining saw: a dataset listing camera2 first still puts
    camera1 first, so the actions stay SmolVLA's."""
    reference, path = smolvla
    cfg = smolmem_config(path)
    cfg.input_features = dict(reversed(list(cfg.input_features.items())))
    policy = SmolMemPolicy(cfg).eval()
    assert policy.camera_keys == list(CAMERAS)
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(8))
    torch.testing.assert_close(policy.predict_action_chunk(batch(), noise=noise.clone()),
                               reference.predict_action_chunk(batch(), noise=noise.clone()), atol=1e-5, rtol=1e-4)


def test_one_training_step_gives_smolvlas_loss_and_trains_its_projections(smolvla):
    reference, path = smolvla
    policy = SmolMemPolicy(smolmem_config(path)).train()
    torch.manual_seed(5)
    expected, _ = reference.forward(batch(with_actions=True))
    torch.manual_seed(5)
    got, _ = policy.forward(batch(with_actions=True))
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-4)
    got.backward()
    flow = policy.model.backbone.flow
    assert flow.state_proj.weight.grad is not None and flow.action_in_proj.weight.grad is not None
    assert not any(p.requires_grad for p in flow.vlm_with_expert.vlm.parameters())  # the VLM stays frozen


def test_with_memory_on_the_gate_starts_closed_and_the_bank_fills(smolvla):
    reference, path = smolvla
    policy = SmolMemPolicy(smolmem_config(path, use_memory=True, memory_capacity=4)).eval()
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(3))
    expected = reference.predict_action_chunk(batch(), noise=noise.clone())
    for _ in range(2):  # the first chunk (empty bank) and one after a write: both SmolVLA's
        torch.testing.assert_close(policy.predict_action_chunk(batch(), noise=noise.clone()), expected,
                                   atol=1e-5, rtol=1e-4)
        policy._step += 1
    assert policy.memory_entries == 2
    assert policy.model.backbone.flow.memory_read.gate.item() == 0.0


def test_a_saved_checkpoint_reloads_without_the_smolvla_one(smolvla, tmp_path):
    import shutil

    reference, path = smolvla
    copy = tmp_path / "smolvla"
    shutil.copytree(path, copy)
    policy = SmolMemPolicy(smolmem_config(copy, use_memory=True)).eval()
    policy.save_pretrained(tmp_path / "smolmem")
    shutil.rmtree(copy)  # the SmolVLA checkpoint is gone: the SmolMem one carries its config and weights
    saved = json.loads((tmp_path / "smolmem" / "config.json").read_text())
    assert saved["init_from"] == str(copy) and json.loads(saved["smolvla_config"])["num_vlm_layers"] == 2
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "smolmem").eval()
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(loaded.predict_action_chunk(batch(), noise=noise.clone()),
                               reference.predict_action_chunk(batch(), noise=noise.clone()), atol=1e-5, rtol=1e-4)


def test_another_policy_type_is_a_clear_error(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"type": "act"}))
    with pytest.raises(SmolMemError, match="'act' policy checkpoint.*SmolVLA"):
        SmolMemPolicy(smolmem_config(tmp_path))


def test_weights_that_do_not_fit_their_config_name_what_differs(smolvla, tmp_path):
    import shutil

    from safetensors.torch import load_file, save_file

    _, path = smolvla
    shutil.copytree(path, tmp_path / "bad")
    weights = load_file(str(tmp_path / "bad" / "model.safetensors"))
    weights["model.state_proj.weight"] = torch.zeros(64, 16)  # a SmolVLA with another max_state_dim
    save_file(weights, str(tmp_path / "bad" / "model.safetensors"))
    with pytest.raises(SmolMemError, match=r"state_proj.weight: checkpoint \(64, 16\), SmolMem \(64, 32\)"):
        SmolMemPolicy(smolmem_config(tmp_path / "bad"))


def test_each_policys_own_processors_give_the_same_actions_from_one_raw_observation(smolvla):
    """What a user runs: a raw frame and its task string through each policy's pre- and postprocessor (the same
    dataset statistics, as lerobot-train gives a fine-tune), SmolVLA's tokenizer and instruction length."""
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

    from smolmem.policy.processor_smolmem import make_smolmem_pre_post_processors

    reference, path = smolvla
    stats = {OBS_STATE: {"mean": torch.linspace(-1, 1, STATE), "std": torch.full((STATE,), 2.0)},
             "action": {"mean": torch.linspace(0, 1, ACTION), "std": torch.full((ACTION,), 3.0)}}
    cfg = smolmem_config(path)
    policy = SmolMemPolicy(cfg).eval()
    g = torch.Generator().manual_seed(7)
    frame = {k: torch.rand(3, 480, 640, generator=g) for k in CAMERAS}
    frame |= {OBS_STATE: torch.randn(STATE, generator=g), "task": "pick up the red cube and put it in the bowl"}
    noise = torch.randn(1, CHUNK, reference.config.max_action_dim, generator=g)
    actions = []
    for pol, make in ((reference, make_smolvla_pre_post_processors), (policy, make_smolmem_pre_post_processors)):
        pre, post = make(pol.config, dataset_stats=stats)
        batch = pre(dict(frame))
        actions.append((batch[OBS_LANGUAGE_TOKENS], post(pol.predict_action_chunk(batch, noise=noise.clone()))))
    (ids_ref, act_ref), (ids, act) = actions
    assert torch.equal(ids, ids_ref)
    torch.testing.assert_close(act, act_ref, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_lerobot_train_fine_tunes_smolmem_from_smolvla_and_lerobot_eval_runs_it(smolvla, cue_dataset, tmp_path):
    """`lerobot-train --policy.type=smolmem --policy.init_from=<SmolVLA>` on a twin dataset (its own camera names,
    as LeRobot keeps them for a fresh policy), then `lerobot-eval --policy.path` on the checkpoint alone, with the
    SmolVLA checkpoint out of reach."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    bin_dir = Path(sys.executable).parent
    _, path = smolvla
    source = tmp_path / "smolvla"
    shutil.copytree(path, source)

    def run(args):
        proc = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-4000:])
        return proc

    out = tmp_path / "run"
    proc = run([str(bin_dir / "lerobot-train"), "--policy.type=smolmem", f"--policy.init_from={source}",
         "--policy.use_world_model=false", "--policy.chunk_size=10", "--policy.n_action_steps=10",
         "--policy.memory_group_size=2", "--policy.memory_dim=32", "--policy.memory_heads=2",
         "--policy.push_to_hub=false", "--policy.device=cpu", f"--dataset.repo_id={cue_dataset.repo_id}",
         f"--dataset.root={cue_dataset.root}", "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2",
         f"--output_dir={out}"])
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert saved["init_from"] == str(source) and saved["smolvla_config"]
    assert "take its camera slots in the dataset's order: observation.images.top -> observation.images.camera1" \
        in proc.stderr
    assert [k for k in saved["input_features"] if k.startswith("observation.images.")] == [
        "observation.images.top", "observation.images.wrist"]
    shutil.rmtree(source)
    eval_out = tmp_path / "eval"
    run([str(bin_dir / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=smolmem", "--env.task=SO101CueRecall-v0",
         "--env.image_size=64", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
         f"--output_dir={eval_out}"])
    assert json.loads((eval_out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_inference_dtypes_bf16_runs_close_and_int8_is_a_clear_error(smolvla):
    """bf16 weights for the VLM (as SmolVLA's own Hub load has them) keep the actions within rounding; int8 is refused
    with the reason rather than failing inside LeRobot's layers."""
    reference, path = smolvla
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(9))
    expected = reference.predict_action_chunk(batch(), noise=noise.clone())
    policy = SmolMemPolicy(smolmem_config(path)).eval()
    policy.set_inference_dtype(torch.bfloat16)
    torch.testing.assert_close(policy.predict_action_chunk(batch(), noise=noise.clone()), expected, atol=2e-2,
                               rtol=2e-2)
    with pytest.raises(SmolMemError, match="int8 does not apply to a policy started from SmolVLA"):
        SmolMemPolicy(smolmem_config(path)).eval().set_inference_dtype("int8")


def test_more_action_values_than_the_smolvla_takes_is_a_clear_error(smolvla):
    _, path = smolvla
    cfg = smolmem_config(path)
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (40,))}
    with pytest.raises(SmolMemError, match="actions have 40 values.*at most 32"):
        SmolMemPolicy(cfg)


def test_a_checkpoint_without_the_unused_lm_head_loads_and_one_without_an_expert_weight_does_not(smolvla, tmp_path):
    import shutil

    from safetensors.torch import load_file, save_file

    reference, path = smolvla
    for name, drop in (("no_head", "model.vlm_with_expert.vlm.lm_head.weight"),
                       ("no_expert", "model.action_out_proj.weight")):
        shutil.copytree(path, tmp_path / name)
        weights = load_file(str(tmp_path / name / "model.safetensors"))
        del weights[drop]
        save_file(weights, str(tmp_path / name / "model.safetensors"))
    noise = torch.randn(2, CHUNK, reference.config.max_action_dim, generator=torch.Generator().manual_seed(10))
    policy = SmolMemPolicy(smolmem_config(tmp_path / "no_head")).eval()
    torch.testing.assert_close(policy.predict_action_chunk(batch(), noise=noise.clone()),
                               reference.predict_action_chunk(batch(), noise=noise.clone()), atol=1e-5, rtol=1e-4)
    with pytest.raises(SmolMemError, match=r"missing \['action_out_proj.weight'\]"):
        SmolMemPolicy(smolmem_config(tmp_path / "no_expert"))
