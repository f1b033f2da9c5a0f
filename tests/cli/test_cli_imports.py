"""``--import MODULE``: a class of your own, registered with ``models.registry``, is named by a
file's description; ``pgm fit``, ``pgm sample`` and ``pgm report`` rebuild it once its module
is imported on the command line (a data file never chooses the code that runs)."""

from __future__ import annotations

import pytest

from inference.results import load
from models import Demonstrations

pytestmark = pytest.mark.usefixtures("torch_single_thread")

SENSOR = '''
import models
from models import NeighborNoise


@models.registry.register("observation", "cli_test_sensor")
class CliTestSensor(NeighborNoise):
    def describe(self):
        return {"kind": "cli_test_sensor", "p": self.p_correct}

    @classmethod
    def from_description(cls, description, env):
        return cls(env, description["p"])
'''


def test_a_registered_sensor_of_your_own_round_trips_through_the_cli(tmp_path, cli, data_file):
    module = tmp_path / "my_sensor.py"
    module.write_text(SENSOR)
    demos = Demonstrations.load(data_file)
    description = {**demos.meta["model"], "observation": {"kind": "cli_test_sensor", "p": 0.5}}
    path = tmp_path / "own.npz"
    Demonstrations(demos.observations, meta={"model": description}).save(path)
    code, _, err = cli("fit", path, "--restarts", "1")
    assert code == 1 and err.count("\n") == 1, err
    assert "unknown observation kind 'cli_test_sensor'" in err and "--import MODULE" in err
    out = tmp_path / "fit.json"
    code, _, err = cli("fit", path, "--import", module, "--restarts", "1", "--quiet",
                       "--output", out)
    assert code == 0, err
    assert load(out).model_description["observation"] == {"kind": "cli_test_sensor", "p": 0.5}
    code, report, err = cli("report", out, "--import", module)
    assert code == 0 and "result kind" in report, err
    code, _, err = cli("sample", path, "--import", module, "--samples", "20", "--chains", "1",
                       "--quiet")
    assert code == 0, err


@pytest.mark.parametrize("name, needle", [
    ("no_such_module_xyz", "ModuleNotFoundError"), ("bad name!", "expected a module name"),
    ("missing.py", "no such Python file"),
])
def test_bad_imports_are_one_line(cli, data_file, name, needle):
    code, _, err = cli("fit", data_file, "--import", name)
    assert code == 1 and err.count("\n") == 1 and needle in err and "--import" in err, err


def test_a_module_that_raises_is_named(tmp_path, cli, data_file):
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('broken on purpose')\n")
    code, _, err = cli("report", tmp_path / "x.json", "--import", broken)
    assert code == 1 and "RuntimeError: broken on purpose" in err and "broken.py" in err, err
