"""`smolmem info policy`: the parameter/FLOP table per part, and the size rules it checks."""

from smolmem.cli.main import main as cli
from smolmem.policy.modeling_smolmem import SmolMemPolicy
from smolmem.policy.report import policy_config, tables


def test_info_policy_prints_every_part(capsys):
    assert cli(["info", "policy", "--backbone", "tiny", "--image-size", "64"]) == 0
    out = capsys.readouterr().out
    for part in ("action expert", "memory (PCMB)", "world model", "language model", "total"):
        assert part in out
    assert "on top of a chunk" in out and "vs SmolVLA's 450 M" in out


def test_flop_table_counts_memory_expert_and_world_model():
    rows = {r.part: r for r in tables(SmolMemPolicy(policy_config("tiny", image_size=64)))}
    assert rows["action expert"].gflops > 0 and rows["memory (PCMB)"].gflops > 0
    assert rows["world model (frozen in stage 2)"].gflops > 0  # the fused encoder kernel is counted too
    assert rows["action expert"].params == sum(
        p.numel() for p in SmolMemPolicy(policy_config("tiny", image_size=64)).model.expert.parameters())
