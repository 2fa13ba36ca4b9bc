import pytest

from xrm_teleop.config import from_mapping
from xrm_teleop.errors import ConfigError
from xrm_teleop.events import EventLog
from xrm_teleop.predict.policies import (
    FeedbackPolicy,
    PolicyConfig,
    SwitchCue,
    TactorRule,
    make_policy,
    preset_config,
)
from xrm_teleop.signals import JointCommand, Prediction, ServoReadings

CMD = JointCommand(active_joint=0, velocity_rad_s=0.0)


def readings(load=(0, 0, 0, 0), contact=False):
    return ServoReadings(
        position=(512,) * 4,
        speed=(0,) * 4,
        load=tuple(load),
        voltage=(111,) * 4,
        temperature=(30,) * 4,
        moving=(False,) * 4,
        goal=(512,) * 4,
        contact=contact,
        torque_nm=(0.0,) * 4,
    )


def shoulder(policy, load=0, value=0.0, command=CMD, per_joint=()):
    cue = policy.step(
        readings((load, 0, 0, 0)), Prediction(value=value, per_joint=per_joint), command
    )
    return cue.intensity


@pytest.mark.parametrize(
    ("preset", "threshold", "use_pred"),
    [("reactive", 420, False), ("training", 650, False), ("predictive", 900, True)],
)
def test_paper_policies_fire_strictly_above_threshold(preset, threshold, use_pred):
    p = make_policy(preset)

    def at(x):
        return shoulder(p, value=x) if use_pred else shoulder(p, load=x)

    assert at(threshold)[0] == 0.0  # "more than 420": exactly 420 does not fire
    assert at(threshold + 1)[0] == 1.0
    if use_pred:
        assert at(threshold + 1e-6)[0] == 1.0
    assert at(threshold - 1)[0] == 0.0
    # only the shoulder tactor is used by the paper's policies
    assert at(threshold + 50)[1:] == (0.0, 0.0, 0.0)


def test_greater_equal_comparison_fires_at_threshold():
    cfg = PolicyConfig(tactors={"shoulder": TactorRule("load", threshold=420.0, comparison=">=")})
    p = FeedbackPolicy(cfg)
    assert shoulder(p, load=419)[0] == 0.0
    assert shoulder(p, load=420)[0] == 1.0


def test_load_direction_bit_is_ignored():
    p = make_policy("reactive")
    assert shoulder(p, load=0x400 | 421)[0] == 1.0  # CW, magnitude 421
    assert shoulder(p, load=0x400 | 420)[0] == 0.0  # raw 1444 but magnitude 420


def test_none_policy_never_fires():
    p = make_policy("none")
    for load, value in [(1023, 0.0), (0, 1e6), (1023, 1e6)]:
        assert shoulder(p, load=load, value=value) == (0.0, 0.0, 0.0, 0.0)


def test_reactive_ignores_prediction_and_predictive_ignores_load():
    assert shoulder(make_policy("reactive"), load=0, value=5000.0)[0] == 0.0
    assert shoulder(make_policy("predictive"), load=1023, value=0.0)[0] == 0.0


def test_per_tactor_rules_use_per_joint_load_and_prediction():
    cfg = PolicyConfig(
        preset="none",
        tactors={
            "elbow": TactorRule("load", joint="elbow", threshold=100.0),
            "wrist": TactorRule("prediction", joint="wrist", threshold=50.0),
        },
    )
    events = EventLog()
    p = FeedbackPolicy(cfg, events)
    cue = p.step(readings((0, 101, 0, 0)), Prediction(per_joint=(0.0, 0.0, 51.0, 0.0)), CMD)
    assert cue.intensity == (0.0, 1.0, 1.0, 0.0)
    cue = p.step(readings((0, 100, 0, 0)), Prediction(per_joint=(0.0, 0.0, 50.0, 0.0)), CMD)
    assert cue.intensity == (0.0, 0.0, 0.0, 0.0)
    # without a GVF set the wrist prediction is missing: never fires, warns once
    for _ in range(3):
        assert p.step(readings(), Prediction(value=1e9), CMD).intensity[2] == 0.0
    assert [e.kind for e in events.events if e.kind == "warning"] == ["warning"]


def test_graded_mode_is_proportional_and_saturates():
    rule = TactorRule("load", threshold=400.0, mode="graded", span=200.0, intensity=0.8)
    p = FeedbackPolicy(PolicyConfig(tactors={"shoulder": rule}))
    assert shoulder(p, load=400)[0] == 0.0
    assert shoulder(p, load=450)[0] == pytest.approx(0.8 * 50 / 200)
    assert shoulder(p, load=500)[0] == pytest.approx(0.8 * 100 / 200)
    assert shoulder(p, load=600)[0] == pytest.approx(0.8)
    assert shoulder(p, load=1000)[0] == pytest.approx(0.8)


def test_hysteresis_holds_until_below_threshold_minus_band():
    rule = TactorRule("load", threshold=420.0, hysteresis=20.0)
    p = FeedbackPolicy(PolicyConfig(tactors={"shoulder": rule}))
    assert shoulder(p, load=410)[0] == 0.0  # in the band but never switched on
    assert shoulder(p, load=421)[0] == 1.0
    assert shoulder(p, load=401)[0] == 1.0  # held: above 400
    assert shoulder(p, load=400)[0] == 0.0  # strict: 400 is not above 400
    assert shoulder(p, load=410)[0] == 0.0  # off again; needs > 420 to come back


def test_min_on_time_counts_ticks():
    rule = TactorRule("load", threshold=420.0, min_on_s=0.15)
    p = FeedbackPolicy(PolicyConfig(tactors={"shoulder": rule}, period_s=0.05))
    seq = [shoulder(p, load=x)[0] for x in (500, 0, 0, 0, 0)]
    assert seq == [1.0, 1.0, 1.0, 0.0, 0.0]  # 3 ticks = 150 ms


def test_defaults_have_no_hysteresis_or_min_on_time():
    p = make_policy("reactive")
    assert [shoulder(p, load=x)[0] for x in (500, 0, 421, 420)] == [1.0, 0.0, 1.0, 0.0]


def test_switch_cue_buzzes_new_joint_for_configured_ticks():
    cfg = PolicyConfig(
        preset="none", switch_cue=SwitchCue(enabled=True, duration_s=0.15, intensity=0.6)
    )
    p = FeedbackPolicy(cfg)
    switch = JointCommand(active_joint=2, velocity_rad_s=0.0, switched=True)
    stay = JointCommand(active_joint=2, velocity_rad_s=0.0)
    out = [p.step(readings(), Prediction(), c).intensity for c in (switch, stay, stay, stay)]
    assert out[:3] == [(0.0, 0.0, 0.6, 0.0)] * 3
    assert out[3] == (0.0, 0.0, 0.0, 0.0)
    # a second switch restarts the buzz on the new joint
    again = JointCommand(active_joint=1, velocity_rad_s=0.0, switched=True)
    assert p.step(readings(), Prediction(), again).intensity == (0.0, 0.6, 0.0, 0.0)


def test_switch_cue_off_by_default_and_max_with_rule():
    p = make_policy("reactive")
    sw = JointCommand(active_joint=0, velocity_rad_s=0.0, switched=True)
    assert shoulder(p, load=0, command=sw)[0] == 0.0
    cfg = PolicyConfig(switch_cue=SwitchCue(enabled=True))
    p = FeedbackPolicy(cfg)
    assert shoulder(p, load=500, command=sw)[0] == 1.0  # the load cue wins over the buzz


def test_config_from_mapping_and_errors_name_the_field():
    cfg = from_mapping(
        PolicyConfig,
        {
            "preset": "predictive",
            "tactors": {"hand": {"signal": "load", "joint": "hand", "threshold": 300}},
        },
    )
    rules = cfg.rules()
    assert rules[0].threshold == 900.0
    assert rules[0].signal == "prediction"
    assert rules[3].joint == "hand"
    assert rules[3].threshold == 300.0
    with pytest.raises(ConfigError, match="tactors.hand.joint"):
        from_mapping(PolicyConfig, {"tactors": {"hand": {"joint": "knee"}}})
    with pytest.raises(ConfigError, match="tactors.knee"):
        from_mapping(PolicyConfig, {"tactors": {"knee": {}}})
    with pytest.raises(ConfigError, match="preset"):
        from_mapping(PolicyConfig, {"preset": "psychic"})
    with pytest.raises(ConfigError, match="period_s"):
        FeedbackPolicy(PolicyConfig(period_s=0.0))


def test_preset_config_sets_the_active_rules_threshold_and_keeps_explicit_rules():
    reactive = preset_config("reactive", 130.0)
    assert reactive.rules()[0].threshold == 130.0
    assert [r.signal for r in reactive.rules()[1:]] == ["off", "off", "off"]
    assert preset_config("predictive").rules()[0].threshold == 900.0  # None keeps the paper's
    assert preset_config("none", 55.0).rules()[0].signal == "off"
    custom = {"shoulder": TactorRule("load", threshold=333.0, mode="graded")}
    overridden = preset_config("reactive", 130.0, tactor_rules=custom)
    assert overridden.rules()[0].threshold == 333.0
    assert overridden.rules()[0].mode == "graded"
    cue = SwitchCue(enabled=True)
    assert preset_config("training", switch_cue=cue, period_s=0.01).switch_cue is cue


def test_unknown_preset_name_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown preset 'psychic'"):
        make_policy("psychic")


def test_a_rule_without_a_threshold_gets_the_papers_for_its_signal():
    """A prediction rule defaults to the predictive 900, not the load threshold 420."""
    assert TactorRule("prediction").threshold == 900.0
    assert TactorRule("load").threshold == 420.0
    rule = from_mapping(TactorRule, {"signal": "prediction", "joint": "elbow"})
    assert rule.threshold == 900.0
    assert from_mapping(TactorRule, {"signal": "load", "threshold": 300.0}).threshold == 300.0


def test_the_primary_prediction_is_its_own_joints_not_the_shoulders():
    """A learner predicting the elbow's load: its value drives an elbow rule, never a
    shoulder one (that prediction is missing, so it never fires and is warned of)."""
    from xrm_teleop.predict.learner import Learner, LearnerConfig

    pred = Learner(LearnerConfig(joint="elbow")).step(readings((0, 300, 0, 0)))
    assert pred.joint == 1
    cfg = PolicyConfig(
        preset="none",
        tactors={
            "shoulder": TactorRule("prediction", joint="shoulder", threshold=-1.0),
            "elbow": TactorRule("prediction", joint="elbow", threshold=-1.0),
        },
    )
    events = EventLog()
    cue = FeedbackPolicy(cfg, events).step(readings(), pred, CMD)
    assert cue.intensity[:2] == (0.0, 1.0)
    assert any("shoulder prediction" in e.message for e in events.events)
