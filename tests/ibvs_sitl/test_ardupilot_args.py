"""What a real ArduCopter run is given: the parameter files on ArduCopter's command line and the
companion's output, in the paper's mode and in the level mode."""

from ibvs_sitl.ardupilot_sitl import ARDUPILOT_LEVEL_PARM, ARDUPILOT_PARM, arducopter_args, companion_for_ardupilot
from ibvs_sitl.case import load_case
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.shipped import resolve_case


def _defaults(args: list[str]) -> list[str]:
    return args[args.index("--defaults") + 1].split(",")


def test_the_level_mode_adds_level_parm_and_sends_attitude_targets(tmp_path):
    for name, level in (("case1", False), ("case1-level", True)):
        case = load_case(resolve_case(name))
        args = arducopter_args(tmp_path / "arducopter", tmp_path, plant_config_for(case), 9002, 5760, 14550, level=level)
        files = _defaults(args)
        assert files[0] == str(ARDUPILOT_PARM) and files[-1] == str(tmp_path.resolve() / "sitl-only.parm")
        assert (str(ARDUPILOT_LEVEL_PARM) in files) is level
        output = companion_for_ardupilot(companion_config_for(case), 14550).output
        assert output.attitude_from_spring is level and output.mode == "rates"
