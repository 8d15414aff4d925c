"""The dashboard's options: one typed value from the command line to the logger process."""

import json

import pytest

from abs_hil.cli import build_parser
from abs_hil.commands.options import rerun_options
from abs_hil.runtime.rerun_options import RERUN_MODES, VIEWER_GRPC_URL, RerunOptions, web_viewer_url


def test_the_options_reach_the_logger_process_unchanged_through_json():
    options = RerunOptions(mode="connect", url="rerun+http://127.0.0.1:9000/proxy").for_run(
        "abc123", {"spin_up_threshold_kmh": 70.0, "min_threshold_kmh": 5.0}, 12.5)
    assert RerunOptions.from_json(json.loads(json.dumps(options.as_json()))) == options


def test_the_command_line_defaults_are_the_options_defaults():
    args = build_parser().parse_args(["run"])
    assert rerun_options(args) == RerunOptions()
    assert RerunOptions().mode == "save" and RerunOptions().url == VIEWER_GRPC_URL


def test_an_unknown_mode_is_refused_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="rerun mode 'live': allowed " + ", ".join(RERUN_MODES)):
        RerunOptions(mode="live")


def test_the_web_viewer_address_names_its_data_source_url_encoded():
    assert web_viewer_url(9090, 9876) == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
