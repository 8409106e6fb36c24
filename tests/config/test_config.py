"""Config loading: presets, extends, overrides, and the content of every error message."""

import os
import subprocess

import pytest

from wvn_plugins.config import load_config, presets
from wvn_plugins.core.errors import ConfigError
from tests.support.cli import WVN



def write(tmp_path, text, name="my.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(source, *overrides) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(source, list(overrides))
    return str(info.value)


@pytest.mark.parametrize("name", ["offline", "paper-stego", "paper-slic", "dino-random", "release"])
def test_every_preset_validates_with_the_shared_values(name):
    config = load_config(name)
    assert config.learning.w_trav == 0.03 and config.learning.w_reco == 0.5
    assert config.supervision.d_sup == 0.1 and config.mission.d_mis == 0.2
    assert config.score.name == "traction"
    assert config.backbone.params  # plugin defaults were filled in


def test_required_presets_wire_the_documented_plugins():
    wiring = {n: (p["backbone"]["name"], p["subsampler"]["name"], p["inference"]["name"]) for n, p in presets().items()}
    assert wiring["paper-stego"] == ("stego", "stego_knn", "pixel")
    assert wiring["paper-slic"] == ("dino", "slic", "segment")
    assert wiring["offline"] == ("multiscale", "slic", "segment")
    assert wiring["dino-random"][1] == "random"
    assert load_config("paper-slic").backbone.params["model"] == "vit_small_patch16_224.dino"


@pytest.mark.parametrize("name", ["paper-stego", "paper-slic", "dino-random", "release"])
def test_paper_presets_do_as_the_release_where_the_paper_is_silent(name):
    config = load_config(name)
    assert config.image_resize == "crop"
    assert (config.supervision.window, config.supervision.footprint_tau) == ("straight", "newer")
    assert (config.mission.spacing, config.mission.reprojection_from) == ("base", "newest_node")
    offline = load_config("offline")  # the embedded default keeps this project's ways
    assert (offline.image_resize, offline.supervision.window, offline.mission.spacing) == ("squash", "track", "camera")


def test_extends_overrides_keys_and_keeps_the_rest(tmp_path):
    path = write(tmp_path, "extends: paper-slic\nlearning: {lr: 0.0005}\nsubsampler: {params: {n_segments: 50}}\n")
    config = load_config(path)
    assert config.learning.lr == 0.0005
    assert config.learning.w_reco == 0.5  # untouched keys come from the preset
    assert config.subsampler.params["n_segments"] == 50
    assert config.subsampler.params["compactness"] == 10.0


def test_extends_a_file_relative_to_the_extending_file(tmp_path):
    write(tmp_path, "extends: offline\nlearning: {seed: 7}\n", "base.yaml")
    (tmp_path / "sub").mkdir()
    path = write(tmp_path / "sub", "extends: ../base.yaml\nlearning: {lr: 0.01}\n")
    config = load_config(path)
    assert (config.learning.seed, config.learning.lr) == (7, 0.01)


def test_changing_a_slots_plugin_drops_the_old_plugins_params(tmp_path):
    path = write(tmp_path, "extends: paper-slic\nsubsampler: random\n")
    config = load_config(path)
    assert config.subsampler.name == "random" and "n_segments" not in config.subsampler.params


def test_overrides_from_the_command_line(tmp_path):
    config = load_config("offline", ["learning.lr=0.002", "subsampler.params.n_segments=64", "mission.image_max_age=null"])
    assert config.learning.lr == 0.002 and config.subsampler.params["n_segments"] == 64
    assert config.mission.image_max_age is None
    assert "expected KEY.PATH=VALUE" in error_of("offline", "learning.lr")


def test_set_naming_another_plugin_starts_its_params_afresh():
    config = load_config("offline", ["subsampler.name=random"])
    assert config.subsampler.name == "random" and "n_segments" not in config.subsampler.params
    # params given with --set stay, before or after the name
    before = load_config("offline", ["subsampler.params.n=7", "subsampler.name=random"])
    after = load_config("offline", ["subsampler.name=random", "subsampler.params.n=7"])
    assert before.subsampler.params["n"] == after.subsampler.params["n"] == 7
    # the same name again keeps the preset's params
    same = load_config("offline", ["subsampler.name=slic"])
    assert same.subsampler.params["n_segments"] == 100
    # a param of the old plugin given with --set is an error that names the new plugin and the --set
    message = error_of("offline", "subsampler.params.n_segments=64", "subsampler.name=random")
    assert "unknown key 'subsampler.params.n_segments' (--set subsampler.params.n_segments=64)" in message
    assert "valid keys of plugin 'random': n" in message


def test_unknown_plugin_lists_available_and_says_it_may_not_be_installed(tmp_path):
    path = write(tmp_path, "extends: offline\nbackbone: {name: dinov9}\n")
    message = error_of(path)
    assert "backbone 'dinov9' is not available (plugin may not be installed)" in message
    assert "dino, multiscale, stego" in message
    assert f"{path}:2" in message  # the file and line that named it


def test_unknown_key_names_path_line_and_valid_keys(tmp_path):
    path = write(tmp_path, "extends: offline\nlearning:\n  lr: 0.001\n  batch_nodez: 8\n")
    message = error_of(path)
    assert "unknown key 'learning.batch_nodez'" in message and f"{path}:4" in message
    assert "batch_nodes" in message and "k_sigma" in message  # the valid keys


def test_unknown_top_level_key(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlerning: {lr: 0.1}\n"))
    assert "unknown key 'lerning'" in message and "valid keys of 'the top level'" in message
    assert "learning" in message


def test_unknown_plugin_param_lists_the_plugins_params(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nsubsampler: {params: {n_segmentz: 10}}\n"))
    assert "unknown key 'subsampler.params.n_segmentz'" in message
    assert "valid keys of plugin 'slic'" in message and "n_segments" in message and "compactness" in message


def test_wrong_type_names_key_value_and_expected(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlearning: {lr: 'fast'}\n"))
    assert "learning.lr" in message and "'fast' (str)" in message
    assert "valid number" in message and "expected float" in message and "Adam learning rate" in message


def test_integer_key_rejects_float_and_bool(tmp_path):
    assert "learning.batch_nodes" in error_of(write(tmp_path, "extends: offline\nlearning: {batch_nodes: 8.5}\n"))
    assert "True (bool)" in error_of(write(tmp_path, "extends: offline\nlearning: {batch_nodes: true}\n"))


def test_out_of_range_value(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlearning: {target_fpr: 1.5}\n"))
    assert "learning.target_fpr" in message and "1.5 (float)" in message and "less than 1" in message
    message = error_of(write(tmp_path, "extends: offline\nsubsampler: {params: {n_segments: 0}}\n"))
    assert "subsampler.params.n_segments" in message and "0 (int)" in message


def test_a_setting_the_chosen_rule_never_reads_is_refused(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlearning: {threshold_tau: 0.5}\n"))
    assert "learning" in message and "threshold_tau 0.5 with threshold_rule 'otsu'" in message
    assert "threshold_tau: null, or threshold_rule: roc" in message
    config = load_config(write(tmp_path, "extends: offline\nlearning: {threshold_tau: 0.5, threshold_rule: roc}\n"))
    assert config.learning.threshold_tau == 0.5  # the ROC reads it


def test_bad_choice_lists_the_choices(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlearning: {confidence: cubic}\n"))
    assert "learning.confidence" in message and "'gaussian' or 'linear'" in message


def test_all_problems_are_reported_at_once(tmp_path):
    message = error_of(write(tmp_path, "extends: offline\nlearning: {lr: -1, seed: x}\nruntime: {device: tpu}\n"))
    assert message.count("(1)") == 1 and "(3)" in message
    assert "learning.lr" in message and "learning.seed" in message and "runtime.device" in message


def test_missing_slot_without_extends(tmp_path):
    message = error_of(write(tmp_path, "backbone: multiscale\n"))
    assert "missing key 'subsampler'" in message


def test_bad_extends(tmp_path):
    assert "not a preset" in error_of(write(tmp_path, "extends: ofline\n"))
    assert "offline" in error_of(write(tmp_path, "extends: ofline\n"))
    write(tmp_path, "extends: b.yaml\n", "a.yaml")
    write(tmp_path, "extends: a.yaml\n", "b.yaml")
    assert "cycle" in error_of(tmp_path / "a.yaml")
    assert "cannot be read" in error_of(write(tmp_path, "extends: nowhere.yaml\n"))


def test_yaml_cannot_instantiate_python_objects(tmp_path):
    marker = tmp_path / "pwned"
    path = write(tmp_path, f"extends: offline\ndescription: !!python/object/apply:os.system ['touch {marker}']\n")
    assert "not valid YAML" in error_of(path)
    assert not marker.exists()


def test_not_a_mapping_and_broken_yaml(tmp_path):
    assert "expected a mapping" in error_of(write(tmp_path, "- a\n- b\n"))
    assert "not valid YAML" in error_of(write(tmp_path, "learning: {lr: [\n"))
    assert "neither a YAML file nor a preset" in error_of("no-such-preset")


def test_cli_errors_are_one_paragraph_without_traceback_unless_debug(tmp_path):
    path = write(tmp_path, "extends: offline\nlearning: {lr: fast}\n")
    env = {k: v for k, v in os.environ.items() if k != "WVN_DEBUG"}
    result = subprocess.run([WVN, "config", "check", str(path)], capture_output=True, text=True, env=env)
    assert result.returncode == 2
    assert result.stderr.startswith("wvn: error: ") and "learning.lr" in result.stderr
    assert "Traceback" not in result.stderr and result.stderr.count("\n\n") == 0
    debug = subprocess.run([WVN, "--debug", "config", "check", str(path)], capture_output=True, text=True, env=env)
    assert debug.returncode != 0 and "Traceback" in debug.stderr and "ConfigError" in debug.stderr


def test_cli_show_prints_the_resolved_config_that_loads_back(tmp_path):
    result = subprocess.run([WVN, "config", "show", "paper-slic", "--set", "learning.seed=3"],
                            capture_output=True, text=True, check=True)
    resolved = write(tmp_path, result.stdout, "resolved.yaml")
    again = load_config(resolved)
    assert again.learning.seed == 3 and again.backbone.params["model"] == "vit_small_patch16_224.dino"
    assert again == load_config("paper-slic", ["learning.seed=3"])
