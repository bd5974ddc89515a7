"""Every stage a sweep file may name has a CLI whose flags the [options] check can read."""
from compare.sweep.file import CLI_OF, STAGE_ORDER, _stage_parser


def test_every_sweep_stage_has_a_cli_for_its_options():
    for stage in (*STAGE_ORDER, "report"):
        assert stage in CLI_OF, stage
        assert _stage_parser(stage)._option_string_actions
