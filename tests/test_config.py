"""Bad configs are rejected with the key (and the file) named."""

import pytest

from roam_mav.config import ConfigError, load_config


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text('base = "tuned"\n' + text)
    return p


def test_presets_load():
    assert load_config("paper").mpc.control_horizon == 30
    assert load_config("tuned").mpc.backend in ("osqp", "daqp")


@pytest.mark.parametrize("text, key, words", [
    ("[mpc]\ncontrol_horizon = 51\n", "mpc.control_horizon", "exceeds the prediction horizon"),
    ("[vehicle]\nmass_kg = 0.0\n", "vehicle.mass_kg", "> 0"),
    ("[vehicle]\nmass_kg = -1.0\n", "vehicle.mass_kg", "> 0"),
    ("[mpc]\nbogus = 1\n", "mpc.bogus", "unknown key"),
    ("[mpc]\nq_diag = [1.0, 2.0]\n", "mpc.q_diag", "expected 12 values"),
    ("[mpc]\nprediction_horizon = \"30\"\n", "mpc.prediction_horizon", "expected an integer"),
    ("[mpc]\nbackend = \"cvx\"\n", "mpc.backend", "must be one of"),
    ("[observer.ast_smo]\nk1_base = [1.0, 1.0, 1.0, 1.0, 1.0, -1.0]\n", "observer.ast_smo.k1_base[5]", "> 0"),
    ("[vehicle]\nthrust_max_n = 5.0\n", "vehicle.thrust_max_n", "cannot hover"),
    ("[mpc]\nu_min = [20.0, -1.0, -1.0, -1.0]\n", "mpc.u_min[0]", "below u_max"),
    ("[disturbance]\nnoise_std = [0.1, 0.1, 0.1, 0.1, 0.1, nan]\n", "disturbance.noise_std[5]", "finite"),
    ("[controllers.roam]\nobserver = \"luenberger\"\n", "controllers.roam.observer", "must be one of"),
])
def test_bad_values_name_the_key_and_file(tmp_path, text, key, words):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert ei.value.key == key, msg
    assert words in msg
    assert str(p) in msg


def test_missing_required_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[vehicle]\nmass_kg = 1.0\n")
    with pytest.raises(ConfigError, match="required key is missing"):
        load_config(p)


def test_syntax_error_and_missing_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[mpc\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="no preset"):
        load_config("no_such_preset")


def test_override_changes_hash():
    a, b = load_config("tuned"), load_config("tuned", {"mpc": {"r_diag": [1.0, 1.0, 1.0, 1.0]}})
    assert a.model_hash() != b.model_hash()
    assert a.model_hash() == load_config("tuned").model_hash()


def test_solver_settings_leave_the_model_hash():
    """The hash names the QP a policy imitates, not how it is solved."""
    a = load_config("tuned")
    b = load_config("tuned", {"mpc": {"backend": "osqp", "osqp": {"eps_abs": 1e-5},
                                      "daqp": {"active_set_warm_start": True}}})
    assert a.model_hash() == b.model_hash()


@pytest.mark.parametrize("preset, over, key, words", [
    ("attitude", {"vehicle": {"thrust_max_n": 8.0}}, "mpc.u_max[0]", "vehicle.thrust_max_n"),
    ("tuned", {"vehicle": {"thrust_min_n": 1.0}}, "mpc.u_min[0]", "vehicle.thrust_min_n"),
    ("tuned", {"mpc": {"u_max": [12.75, 0.5, 0.27, 0.05]}}, "mpc.u_max[1]", "torque_max_n_m[0]"),
    ("attitude", {"mpc": {"u_min": [0.64, -1.6, -0.43, -0.5]}}, "mpc.u_min[1]", "1.5 rad"),
])
def test_mpc_bounds_beyond_the_vehicle_are_refused_naming_both_keys(preset, over, key, words):
    """Defect 5 of issue 11: a 12 N MPC bound on an 8 N vehicle loaded silently."""
    with pytest.raises(ConfigError) as e:
        load_config(preset, over)
    assert e.value.key == key and words in str(e.value)


def test_the_paper_preset_keeps_its_literal_bounds_that_never_bind():
    cfg = load_config("paper")
    assert not cfg.mpc.bounds_within_vehicle and cfg.mpc.u_min[0] == -400.0
    assert load_config("tuned").mpc.bounds_within_vehicle
