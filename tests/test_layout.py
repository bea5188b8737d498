"""Repository layout rules.

1. `furuta_core` never imports rclpy: checked statically (ast: import statements and
   importlib calls with a literal name) and at run time (importing every module of the
   package in a fresh interpreter leaves rclpy out of sys.modules). The same for the
   driver's ROS-free core in `furuta_hw` (HW_CORE: the board session and what it uses).
2. `furuta_bringup` never imports `furuta_bench` at module level (ast: imports outside
   function bodies): furuta_bench imports furuta_bringup, and ``furuta`` loads the harness
   only inside the function that builds the ``bench`` command's options.
3. The eight packages build with colcon as a ROS 2 workspace would: `colcon build` over the
   repository root finds exactly them, installs every executable under
   install/<pkg>/lib/<pkg>/ (where `ros2 run` looks), registers every package in the ament
   index, and an installed executable runs from the install tree.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE = REPO / 'src' / 'furuta_core'

#: package name -> its folder (colcon package root) in the repository.
PACKAGES = {
    'furuta_core': 'src',
    'furuta_ros': 'furuta_ros',
    'furuta_control': 'furuta_control',
    'furuta_sim': 'furuta_sim',
    'furuta_friction': 'furuta_friction',
    'furuta_hw': 'furuta_hw',
    'furuta_bringup': 'furuta_bringup',
    'furuta_bench': 'furuta_bench',
}

#: package -> console scripts installed to lib/<pkg>/ (the setup.py entry points).
EXECUTABLES = {
    'furuta_core': [],
    'furuta_ros': [],
    'furuta_control': ['theta_filter', 'controller'],
    'furuta_sim': ['simulator'],
    'furuta_friction': ['friction_compensator'],
    'furuta_hw': ['driver', 'board_emulator'],
    'furuta_bringup': ['furuta', 'recorder', 'composed', 'viewer'],
    'furuta_bench': ['relay_chain'],
}

#: rclpy itself, and our ROS packages (they all import rclpy).
FORBIDDEN_IN_CORE = ('rclpy',) + tuple(p for p in PACKAGES if p != 'furuta_core')

#: furuta_hw's modules that must stay ROS-free: the board session under the driver node
#: and everything it is built from (unit-tested without ROS: tests/hw/test_session.py).
HW_CORE = ('session', 'link', 'protocol', 'calibration', 'sample_clock')

#: Calls whose first argument, when a string literal, names a module to import.
IMPORT_CALLS = {'import_module', '__import__', 'find_spec', 'import_string'}

PY = f'python{sys.version_info.major}.{sys.version_info.minor}'


# --- 1. furuta_core stays ROS-free -------------------------------------------------------


def _is_forbidden(module: str) -> bool:
    return any(module == f or module.startswith(f + '.') for f in FORBIDDEN_IN_CORE)


def _call_name(func: ast.expr) -> str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return None


def forbidden_imports(source: str, filename: str = '<string>') -> list[tuple[int, str]]:
    """(line, module) of every import of a forbidden module in `source`."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if _is_forbidden(a.name)]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module and _is_forbidden(node.module):
                found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and _call_name(node.func) in IMPORT_CALLS:
            first = node.args[0] if node.args else None
            if (
                isinstance(first, ast.Constant)
                and isinstance(first.value, str)
                and _is_forbidden(first.value)
            ):
                found.append((node.lineno, first.value))
    return found


def _core_sources() -> list[Path]:
    return sorted(CORE.rglob('*.py'))


def test_core_sources_exist() -> None:
    assert (CORE / '__init__.py').is_file(), 'src/furuta_core is not a package'
    assert (CORE / 'py.typed').is_file(), 'src/furuta_core/py.typed is missing'


@pytest.mark.parametrize(
    'source',
    [
        'import rclpy',
        'import os, rclpy.node',
        'from rclpy.node import Node',
        'from rclpy import qos',
        'def f():\n    import rclpy',
        'import importlib\nimportlib.import_module("rclpy.executors")',
        '__import__("rclpy")',
        'from furuta_ros import parameters',
    ],
)
def test_forbidden_import_detector_catches(source: str) -> None:
    assert forbidden_imports(source), source


@pytest.mark.parametrize(
    'source',
    [
        'import numpy',
        'from . import rclpy_free',
        'import rclpyish',
        'x = "rclpy is never imported here"',
        'from ament_index_python.packages import get_package_share_directory',
    ],
)
def test_forbidden_import_detector_allows(source: str) -> None:
    assert not forbidden_imports(source), source


def test_core_never_imports_rclpy_statically() -> None:
    offenders = [
        f'{path.relative_to(REPO)}:{line}: imports {module}'
        for path in _core_sources()
        for line, module in forbidden_imports(path.read_text(), str(path))
    ]
    assert not offenders, 'furuta_core must stay ROS-free:\n' + '\n'.join(offenders)


_IMPORT_ALL = textwrap.dedent(
    """
    import importlib, json, pkgutil, sys, traceback
    sys.path.insert(0, sys.argv[1])
    import furuta_core
    failed, pulled_in_by = {}, None
    names = [m.name for m in pkgutil.walk_packages(furuta_core.__path__, 'furuta_core.')]
    for name in ['furuta_core'] + sorted(names):
        try:
            importlib.import_module(name)
        except Exception:
            failed[name] = traceback.format_exc(limit=3)
        if pulled_in_by is None and 'rclpy' in sys.modules:
            pulled_in_by = name
    print(json.dumps({'modules': names, 'failed': failed, 'rclpy': pulled_in_by}))
    """
)


@pytest.fixture(scope='module')
def core_import_report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """Import every furuta_core module in a fresh interpreter (cwd outside the repo)."""
    cwd = tmp_path_factory.mktemp('core_imports')
    proc = subprocess.run(
        [sys.executable, '-c', _IMPORT_ALL, str(REPO / 'src')],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report: dict[str, object] = json.loads(proc.stdout.strip().splitlines()[-1])
    return report


def test_core_never_imports_rclpy_at_run_time(core_import_report: dict[str, object]) -> None:
    assert core_import_report['rclpy'] is None, (
        f'importing {core_import_report["rclpy"]} loaded rclpy (directly or through a '
        'dependency): furuta_core must stay ROS-free'
    )


def test_every_core_module_imports(core_import_report: dict[str, object]) -> None:
    failed = core_import_report['failed']
    assert isinstance(failed, dict)
    assert not failed, 'furuta_core modules that do not import:\n' + '\n'.join(
        f'{name}:\n{err}' for name, err in failed.items()
    )


@pytest.mark.parametrize('module', HW_CORE)
def test_hw_core_never_imports_rclpy_statically(module: str) -> None:
    path = REPO / 'furuta_hw' / 'furuta_hw' / f'{module}.py'
    offenders = forbidden_imports(path.read_text(), str(path))
    assert not offenders, f'{path.relative_to(REPO)} must stay ROS-free: {offenders}'


def test_hw_core_never_imports_rclpy_at_run_time(tmp_path: Path) -> None:
    code = ('import importlib, sys\n'
            f'sys.path[:0] = [{str(REPO / "src")!r}, {str(REPO / "furuta_hw")!r}]\n'
            f'for name in {HW_CORE!r}:\n'
            '    importlib.import_module("furuta_hw." + name)\n'
            '    assert "rclpy" not in sys.modules, name\n'
            'print("ok")\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == 'ok', (
        f'importing the driver core loaded rclpy (or failed):\n{proc.stderr}')


# --- 2. furuta_bringup does not import furuta_bench at module level -----------------------


def module_level_imports(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module) of every import of ``package`` that runs when the module is imported:
    anywhere but inside a function body (class bodies, ``if`` and ``try`` blocks run)."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.level == 0:
                names = [child.module or '']
            else:
                visit(child)
                continue
            found.extend((child.lineno, n) for n in names
                         if n == package or n.startswith(package + '.'))

    visit(ast.parse(source))
    return found


@pytest.mark.parametrize('source', [
    'import furuta_bench',
    'from furuta_bench.cli import run',
    'try:\n    import furuta_bench.measure\nexcept ImportError:\n    pass',
    'class C:\n    from furuta_bench import report',
])
def test_module_level_import_detector_catches(source: str) -> None:
    assert module_level_imports(source, 'furuta_bench'), source


@pytest.mark.parametrize('source', [
    'def f():\n    from furuta_bench.cli import add_arguments',
    'import furuta_benchmarks',
    'from furuta_bringup import graph',
])
def test_module_level_import_detector_allows(source: str) -> None:
    assert not module_level_imports(source, 'furuta_bench'), source


def test_bringup_never_imports_the_bench_harness_at_module_level() -> None:
    offenders = [
        f'{path.relative_to(REPO)}:{line}: imports {module}'
        for path in sorted((REPO / 'furuta_bringup' / 'furuta_bringup').rglob('*.py'))
        for line, module in module_level_imports(path.read_text(), 'furuta_bench')
    ]
    assert not offenders, ('furuta_bench imports furuta_bringup; furuta_bringup may import it '
                           'only inside a function:\n' + '\n'.join(offenders))


# --- 3. colcon workspace ---------------------------------------------------------------


def _colcon() -> str:
    candidate = Path(sys.executable).parent / 'colcon'
    if candidate.is_file():
        return str(candidate)
    found = shutil.which('colcon')
    if found is None:
        pytest.fail('colcon is not installed (make setup installs colcon-common-extensions)')
    return found


def _colcon_env(ws: Path) -> dict[str, str]:
    """The test's environment without any outer workspace, and colcon's user defaults."""
    env = dict(os.environ)
    for var in (
        'AMENT_PREFIX_PATH',
        'COLCON_PREFIX_PATH',
        'CMAKE_PREFIX_PATH',
        'PYTHONPATH',
        'COLCON_DEFAULTS_FILE',
    ):
        env.pop(var, None)
    env['COLCON_HOME'] = str(ws / 'colcon_home')  # no ~/.colcon/defaults.yaml
    return env


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float) -> str:
    proc = subprocess.run(
        cmd,
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    output = f'$ {" ".join(cmd)}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}'
    assert proc.returncode == 0, f'exit code {proc.returncode}\n{output}'
    return proc.stdout


def _source_tree_artifacts() -> set[Path]:
    """Build residue inside the package folders (colcon must keep it in --build-base)."""
    found: set[Path] = set()
    for folder in PACKAGES.values():
        root = REPO / folder
        found |= {p for p in root.glob('*.egg-info')}
        found |= {p for p in (root / 'build', root / 'install', root / 'log') if p.exists()}
    return found


@pytest.fixture(scope='module')
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    ws = tmp_path_factory.mktemp('colcon_ws')
    yield ws
    shutil.rmtree(ws, ignore_errors=True)


@pytest.fixture(scope='module')
def colcon_install(workspace: Path) -> Path:
    """`colcon build` over the repository root into a temporary build/install tree."""
    env = _colcon_env(workspace)
    before = _source_tree_artifacts()
    _run(
        [
            _colcon(),
            '--log-base',
            str(workspace / 'log'),
            'build',
            '--base-paths',
            str(REPO),
            '--build-base',
            str(workspace / 'build'),
            '--install-base',
            str(workspace / 'install'),
            '--event-handlers',
            'console_cohesion+',
        ],
        cwd=workspace,
        env=env,
        timeout=600,
    )
    new_residue = _source_tree_artifacts() - before
    assert not new_residue, f'colcon wrote build residue into the sources: {new_residue}'
    return workspace / 'install'


def test_ament_package_is_importable() -> None:
    # colcon-ros parses package.xml with ament_package (from ros-jazzy-ament-package).
    import ament_package  # noqa: F401


def test_colcon_finds_exactly_the_packages(workspace: Path) -> None:
    out = _run(
        [
            _colcon(),
            '--log-base',
            str(workspace / 'log_list'),
            'list',
            '--base-paths',
            str(REPO),
        ],
        cwd=workspace,
        env=_colcon_env(workspace),
        timeout=120,
    )
    found = {}
    for line in out.splitlines():
        name, path, kind = line.split('\t')
        found[name] = (Path(path).resolve(), kind)
    expected = {
        name: ((REPO / folder).resolve(), '(ros.ament_python)')
        for name, folder in PACKAGES.items()
    }
    # Anything else (e.g. the package.xml files the ROS wheels put under .venv/share)
    # means a folder lacks its COLCON_IGNORE.
    assert found == expected


def test_colcon_build_installs_executables_and_registers_packages(colcon_install: Path) -> None:
    missing = []
    for pkg, exes in EXECUTABLES.items():
        prefix = colcon_install / pkg
        index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        if not index.is_file():
            missing.append(str(index))
        if not (prefix / 'share' / pkg / 'package.xml').is_file():
            missing.append(str(prefix / 'share' / pkg / 'package.xml'))
        if not (prefix / 'lib' / PY / 'site-packages' / pkg / '__init__.py').is_file():
            missing.append(f'{pkg} python package under {prefix}/lib/{PY}/site-packages')
        for exe in exes:
            path = prefix / 'lib' / pkg / exe
            if not (path.is_file() and os.access(path, os.X_OK)):
                missing.append(str(path))
        assert not (prefix / 'bin').exists(), f'{pkg} installed scripts to bin/, not lib/{pkg}/'
    config = colcon_install / 'furuta_bringup' / 'share' / 'furuta_bringup' / 'config'
    share = config.parent
    for data in ('config/paper.yaml', 'config/foxglove_layout.json', 'urdf/furuta.urdf'):
        if not (share / data).is_file():
            missing.append(str(share / data))
    assert not missing, 'missing from the install tree:\n' + '\n'.join(missing)


def _install_env(install: Path) -> dict[str, str]:
    """What `source install/setup.bash` gives, for Python packages: PYTHONPATH and ament."""
    env = dict(os.environ)
    site = sorted(str(p) for p in install.glob(f'*/lib/{PY}/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join(site)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(str(install / pkg) for pkg in PACKAGES)
    return env


def test_installed_packages_resolve_from_the_install_tree(colcon_install: Path) -> None:
    code = textwrap.dedent(
        """
        import importlib, json, sys
        from ament_index_python.packages import get_package_share_directory
        out = {}
        for name in sys.argv[1:]:
            out[name] = [importlib.import_module(name).__file__,
                         get_package_share_directory(name)]
        print(json.dumps(out))
        """
    )
    proc = subprocess.run(
        [sys.executable, '-c', code, *PACKAGES],
        cwd=colcon_install.parent,
        env=_install_env(colcon_install),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    resolved = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, (module_file, share) in resolved.items():
        assert Path(module_file).is_relative_to(colcon_install / name), (name, module_file)
        assert Path(share) == colcon_install / name / 'share' / name, (name, share)


def test_installed_executable_runs(colcon_install: Path) -> None:
    """`furuta --help` from the install tree (the placeholder's exit 2 is accepted)."""
    exe = colcon_install / 'furuta_bringup' / 'lib' / 'furuta_bringup' / 'furuta'
    proc = subprocess.run(
        [str(exe), '--help'],
        cwd=colcon_install.parent,
        env=_install_env(colcon_install),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    detail = f'exit {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}'
    assert 'Traceback' not in proc.stderr, detail
    placeholder = proc.returncode == 2 and 'not implemented yet' in proc.stderr
    assert proc.returncode == 0 or placeholder, detail
    if proc.returncode == 0:
        assert 'usage' in proc.stdout.lower(), detail


#: Who may import whom among the ROS packages: the shared layer imports no node package,
#: and a node package imports only the layer and the core (bringup composes them all).
MAY_IMPORT = {
    'furuta_ros': {'furuta_core'},
    'furuta_control': {'furuta_core', 'furuta_ros'},
    'furuta_sim': {'furuta_core', 'furuta_ros'},
    'furuta_friction': {'furuta_core', 'furuta_ros'},
    'furuta_hw': {'furuta_core', 'furuta_ros'},
}


@pytest.mark.parametrize('package', sorted(MAY_IMPORT))
def test_packages_import_only_the_layers_below_them(package: str) -> None:
    ours = set(PACKAGES)
    offenders = []
    for path in sorted((REPO / PACKAGES[package] / package).rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                     and node.module else [])
            for name in names:
                top = name.split('.')[0]
                if top in ours and top != package and top not in MAY_IMPORT[package]:
                    offenders.append(f'{path.relative_to(REPO)}:{node.lineno}: {name}')
    assert not offenders, f'{package} may import only {sorted(MAY_IMPORT[package])}:\n' + (
        '\n'.join(offenders))
