"""Joint units: inferred from the values as a real arm records them, converted with its calibration, and a
policy refuses to train on the other convention."""

import json

import numpy as np
import pytest
from recordings import MOTORS, Recording

from smolmem.curate.operations import Target, units
from smolmem.curate.units import DEGREES, RANGE, UNKNOWN, infer_units, read_column
from smolmem.errors import SmolMemError


def _meta(repo, root):
    from smolmem.curate.store import open_meta

    return open_meta(repo, root)


@pytest.mark.parametrize("convention", [RANGE, DEGREES])
def test_a_real_arms_convention_is_read_from_its_encoder_lattice(recording, convention):
    repo, root = recording(Recording(units=convention, cameras={"front": (32, 32)}))
    m = _meta(repo, root)
    finding = infer_units(m.features, root, m.robot_type)
    assert finding.convention == convention
    assert finding.evidence and not finding.declared


def test_continuous_values_inside_100_are_unknown_not_guessed(tmp_path):
    import pandas as pd

    root = tmp_path / "d"
    (root / "data" / "chunk-000").mkdir(parents=True)
    rng = np.random.default_rng(0)
    pd.DataFrame({"observation.state": list(rng.uniform(-60, 60, (200, 6)))}).to_parquet(
        root / "data" / "chunk-000" / "file-000.parquet")
    features = {"observation.state": {"dtype": "float32", "shape": (6,), "names": [f"{m}.pos" for m in MOTORS]}}
    assert infer_units(features, root, "so101_follower").convention == UNKNOWN
    assert infer_units(features, root, "so101_twin").convention == DEGREES


def test_range_to_degrees_matches_what_the_bus_reads_in_degrees(recording, calibration_file, tmp_path):
    repo, root = recording(Recording(units=RANGE, cameras={"front": (32, 32)}))
    _, degrees_root = recording(Recording(units=DEGREES, cameras={"front": (32, 32)}), name="deg")
    out = tmp_path / "converted"
    with pytest.raises(SmolMemError, match="calibration"):
        units(repo, root, Target(out_root=out), to=DEGREES)
    assert not out.exists()
    finding, done = units(repo, root, Target(out_root=out), to=DEGREES, calibration=calibration_file)
    assert finding.convention == RANGE and done.startswith("converted")
    body = slice(0, 5)
    # encoder steps quantise the range mode: 200/span units, < 0.16 degrees here
    np.testing.assert_allclose(read_column(out, "observation.state")[:, body],
                               read_column(degrees_root, "observation.state")[:, body], atol=0.16)
    np.testing.assert_allclose(read_column(out, "observation.state")[:, 5], read_column(root, "observation.state")[:, 5])
    m = _meta(repo, out)
    assert infer_units(m.features, out, m.robot_type).declared
    stats = json.loads((out / "meta" / "stats.json").read_text())
    converted = read_column(out, "observation.state")
    assert stats["observation.state"]["max"][0] == pytest.approx(converted[:, 0].max(), abs=1e-4)  # recomputed
    back = tmp_path / "back"
    units(repo, out, Target(out_root=back), to=RANGE, calibration=calibration_file)
    np.testing.assert_allclose(read_column(back, "observation.state"), read_column(root, "observation.state"), atol=1e-3)


def test_declaring_against_the_evidence_is_refused(recording):
    repo, root = recording(Recording(units=RANGE, cameras={"front": (32, 32)}))
    with pytest.raises(SmolMemError, match="not degrees"):
        units(repo, root, Target(in_place=True), declare=DEGREES)


def test_a_smolmem_policy_refuses_to_train_on_the_other_convention(recording):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from smolmem.policy.configuration_smolmem import SmolMemConfig
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    repo, root = recording(Recording(units=RANGE, cameras={"front": (32, 32)}))
    cfg = SmolMemConfig(backbone="tiny", device="cpu", use_world_model=False, image_size=32,
                        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (6,)),
                                        "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
                        output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))})
    with pytest.raises(SmolMemError, match=r"-100\.\.100.*smolmem curate units"):
        SmolMemPolicy(cfg, dataset_meta=_meta(repo, root))
    cfg.joint_units = RANGE
    SmolMemPolicy(cfg, dataset_meta=_meta(repo, root))


@pytest.mark.parametrize("drive_mode", [0, 1])
def test_conversion_equals_lerobots_own_normalisation(drive_mode):
    """Raw encoder values read by LeRobot's motor bus in -100..100 and in degrees: converting the first gives the
    second (the bus is only asked to normalise; nothing is connected)."""
    from lerobot.motors import Motor, MotorCalibration, MotorNormMode
    from lerobot.motors.feetech import FeetechMotorsBus
    from recordings import CALIBRATION

    from smolmem.curate.units import convert_values

    cal = {m: {**c, "drive_mode": drive_mode if m != "gripper" else 0} for m, c in CALIBRATION.items()}
    calibration = {m: MotorCalibration(**c) for m, c in cal.items()}

    def bus(mode):
        motors = {m: Motor(c["id"], "sts3215", mode if m != "gripper" else MotorNormMode.RANGE_0_100)
                  for m, c in cal.items()}
        return FeetechMotorsBus("/dev/null", motors, calibration=calibration)

    rng = np.random.default_rng(1)
    raws = [{c["id"]: int(rng.integers(c["range_min"], c["range_max"] + 1)) for c in cal.values()} for _ in range(50)]
    as_range = np.array([list(bus(MotorNormMode.RANGE_M100_100)._normalize(r).values()) for r in raws])
    as_degrees = np.array([list(bus(MotorNormMode.DEGREES)._normalize(r).values()) for r in raws])
    names = [f"{m}.pos" for m in MOTORS]
    np.testing.assert_allclose(convert_values(as_range, names, cal, DEGREES), as_degrees, atol=1e-9)
    np.testing.assert_allclose(convert_values(as_degrees, names, cal, RANGE), as_range, atol=1e-9)
