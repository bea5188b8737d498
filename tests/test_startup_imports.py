"""What the light ``furuta`` commands import, and what the console scripts' entry modules do.

``furuta --help``, ``params`` and every ``<command> --help`` answer without scipy,
python-control, matplotlib or rclpy (seconds of imports on a busy machine; those modules
are imported by the commands that use them), and without the benchmark harness
(furuta_bench: for ``bench`` only). Asserted on the modules loaded, never on wall time.
The entry modules every console script imports first use the standard library only, so
their stop handling is in before any heavy import (docs/hand-started.md).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ('rclpy', 'scipy', 'matplotlib', 'control')

#: runs ``furuta ARGS`` as its console script does, then prints the top-level modules loaded
PROBE = """
import json, sys
sys.argv = ['furuta', *sys.argv[1:]]
from furuta_bringup.entry import furuta
try:
    code = furuta()
except SystemExit as exc:
    code = exc.code
print(json.dumps({'code': code, 'modules': sorted({m.split('.')[0] for m in sys.modules})}),
      file=sys.stderr)
"""


def loaded_by(*args: str) -> tuple[int, set[str]]:
    done = subprocess.run([sys.executable, '-c', PROBE, *args], capture_output=True,
                          text=True, timeout=300)
    report = json.loads(done.stderr.strip().splitlines()[-1])
    return report['code'], set(report['modules'])


@pytest.mark.parametrize('args', [
    ['--help'], ['params'], ['bench', '--help'], ['run', '--help'], ['paper', '--help'],
    ['identify', '--help'], ['sweep', '--help'], ['analyze', '--help'], ['design', '--help'],
    ['simulate', '--help'],
], ids=' '.join)
def test_light_commands_import_no_heavy_module(args: list[str]) -> None:
    code, modules = loaded_by(*args)
    assert code in (0, None)
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    # the benchmark harness is furuta_bench's: loaded for `bench` only
    assert ('furuta_bench' in modules) == (args[0] == 'bench'), args


def test_the_probe_sees_heavy_imports() -> None:
    """The same probe on a command that needs scipy (the robust K's linear program): it
    reports it."""
    code, modules = loaded_by('design', '--grid', '2', '--json')
    assert code == 0
    assert 'scipy' in modules


@pytest.mark.parametrize('module', ['furuta_ros.entry', 'furuta_control.entry', 'furuta_sim.entry',
                                    'furuta_friction.entry', 'furuta_hw.entry',
                                    'furuta_bringup.entry', 'furuta_bench.entry'])
def test_entry_modules_import_only_the_standard_library(module: str) -> None:
    probe = (f'import sys; before = set(sys.modules); import {module}; '
             'print(" ".join(sorted({m.split(".")[0] for m in set(sys.modules) - before})))')
    done = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                          timeout=120, check=True)
    new = set(done.stdout.split()) - {'furuta_ros', 'furuta_control', 'furuta_sim',
                                      'furuta_friction', 'furuta_hw', 'furuta_bringup',
                                      'furuta_bench'}
    third_party = {m for m in new if m not in sys.stdlib_module_names}
    assert not third_party, sorted(third_party)


#: a probe's first lines: furuta_bench is not found, as in a workspace built without it
HIDE_BENCH = """
import sys

class NoBench:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] == 'furuta_bench':
            raise ModuleNotFoundError(f'No module named {name!r}', name=name)

sys.meta_path.insert(0, NoBench())
"""


def test_bench_without_its_package_says_what_is_missing() -> None:
    """A workspace without furuta_bench: `furuta bench` names the package, no traceback;
    every other command is unaffected."""
    probe = HIDE_BENCH + ('from furuta_bringup.cli import main\n'
                          'raise SystemExit(main(sys.argv[1:]))\n')
    done = subprocess.run([sys.executable, '-c', probe, 'bench', '--duration', '3'],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert 'Traceback' not in done.stderr
    assert 'furuta bench: the benchmark harness, package furuta_bench, is not installed' in (
        done.stderr)
    other = subprocess.run([sys.executable, '-c', probe, 'params'], capture_output=True,
                           text=True, timeout=300)
    assert other.returncode == 0, other.stderr
