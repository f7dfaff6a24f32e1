"""
Packaging checks: package.xml, setup.cfg/setup.py, import hygiene, scripts and colcon build.

These guard the ament_python packaging that colcon, rosdep and ``ros2 run`` rely on, and the
rule that everything outside :mod:`koopman_nav.nodes` stays importable without ROS 2.
"""

import ast
import configparser
import importlib
import importlib.metadata
import json
import os
from pathlib import Path
import re
import runpy
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import pytest
import setuptools

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'koopman_nav'
VERSION = '0.1.0'
MESSAGE_PACKAGES = {
    'rclpy', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'nav_msgs', 'visualization_msgs',
    'rosgraph_msgs', 'ament_index_python',
}
SCRIPT_DIR = '$base/lib/koopman_nav'
# Sub-packages allowed to import rclpy (skipped, with everything below them, by the import test).
ROS_ADAPTER_PACKAGES = ('koopman_nav.nodes',)
# What the colcon test copies into its workspace: the package's build inputs and nothing else.
PACKAGE_INPUTS = ('package.xml', 'setup.py', 'setup.cfg', 'LICENSE', 'resource', PACKAGE,
                  'config', 'launch')


def _setup_keywords(setup_py, monkeypatch):
    """Run a setup.py with setuptools.setup replaced, and return the keywords it passed."""
    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kwargs: captured.update(kwargs))
    runpy.run_path(str(setup_py), run_name='__main__')
    return captured


# --- package.xml --------------------------------------------------------------------------

def test_package_xml_is_a_format_3_ament_python_package():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO_ROOT / 'package.xml'))  # validates against format 3 rules
    assert pkg.package_format == 3
    assert pkg.name == PACKAGE
    assert pkg.version == VERSION
    assert pkg.description.strip()
    assert pkg.maintainers
    assert [str(lic) for lic in pkg.licenses] == ['Apache-2.0']
    assert pkg.get_build_type() == 'ament_python'
    exec_depends = {dep.name for dep in pkg.exec_depends}
    assert MESSAGE_PACKAGES <= exec_depends, MESSAGE_PACKAGES - exec_depends
    test_depends = {dep.name for dep in pkg.test_depends}
    assert {'python3-pytest', 'python3-hypothesis'} <= test_depends


def test_package_xml_has_no_buildtool_depend_on_ament_python():
    root = ET.parse(REPO_ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert [e.text for e in root.iter('buildtool_depend') if e.text == 'ament_python'] == []
    assert [e.text for e in root.iter('build_type')] == ['ament_python']


def test_versions_agree(monkeypatch):
    import koopman_nav

    keywords = _setup_keywords(REPO_ROOT / 'setup.py', monkeypatch)
    root = ET.parse(REPO_ROOT / 'package.xml').getroot()
    assert keywords['name'] == PACKAGE
    assert root.findtext('version') == keywords['version'] == koopman_nav.__version__ == VERSION


# --- setup.cfg and setup.py ---------------------------------------------------------------

def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(REPO_ROOT / 'setup.cfg')
    assert cfg.get('develop', 'script_dir') == SCRIPT_DIR
    assert cfg.get('install', 'install_scripts') == SCRIPT_DIR
    assert cfg.get('tool:pytest', 'testpaths').split() == ['test']


def test_setup_py_keywords(monkeypatch):
    keywords = _setup_keywords(REPO_ROOT / 'setup.py', monkeypatch)
    assert keywords['install_requires'] == ['setuptools']
    assert keywords['zip_safe'] is True
    assert PACKAGE in keywords['packages']
    assert not any(p == 'test' or p.startswith('test.') for p in keywords['packages'])
    data_files = dict(keywords['data_files'])
    assert data_files['share/ament_index/resource_index/packages'] == ['resource/koopman_nav']
    assert data_files['share/koopman_nav'] == ['package.xml']
    assert (REPO_ROOT / 'resource' / PACKAGE).is_file()
    assert 'console_scripts' in keywords['entry_points']


@pytest.mark.parametrize('layout', ['missing', 'empty', 'populated'])
def test_setup_py_installs_every_config_and_launch_file(tmp_path, monkeypatch, layout):
    shutil.copy(REPO_ROOT / 'setup.py', tmp_path / 'setup.py')
    expected = {}
    if layout != 'missing':
        (tmp_path / 'config').mkdir()
    if layout == 'populated':
        files = {
            'config/prediction.yaml': 'share/koopman_nav/config',
            'config/scenarios/crossing.yaml': 'share/koopman_nav/config/scenarios',
            'config/scenarios/deep/a.yaml': 'share/koopman_nav/config/scenarios/deep',
            'launch/demo.launch.py': 'share/koopman_nav/launch',
        }
        for rel, target in files.items():
            (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / rel).write_text('x: 1\n')
            expected.setdefault(target, []).append(rel)
        (tmp_path / 'config' / '.gitkeep').write_text('')
        (tmp_path / 'config' / '__pycache__').mkdir()
        (tmp_path / 'config' / '__pycache__' / 'x.pyc').write_bytes(b'')
    keywords = _setup_keywords(tmp_path / 'setup.py', monkeypatch)
    config_targets = ('share/koopman_nav/config', 'share/koopman_nav/launch')
    config_entries = {target: sorted(files) for target, files in keywords['data_files']
                      if target.startswith(config_targets)}
    assert config_entries == {target: sorted(files) for target, files in expected.items()}


def _declared_console_scripts():
    """Return the console_scripts list literally written in setup.py."""
    tree = ast.parse((REPO_ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for keyword in node.keywords:
                if keyword.arg == 'entry_points':
                    return ast.literal_eval(keyword.value).get('console_scripts', [])
    raise AssertionError('setup.py has no setup(entry_points=...) literal')


def _resolve(target):
    module_name, _, attr_path = target.partition(':')
    obj = importlib.import_module(module_name.strip())
    for attr in attr_path.strip().split('.'):
        obj = getattr(obj, attr)
    return obj


def test_console_scripts_point_at_callables():
    declared = _declared_console_scripts()
    names = []
    for entry in declared:
        name, sep, target = entry.partition('=')
        assert sep and name.strip() and ':' in target, f'malformed console_scripts entry {entry!r}'
        assert callable(_resolve(target)), entry
        names.append(name.strip())
    assert len(names) == len(set(names)), 'duplicate console_scripts names'


def test_installed_entry_points_match_setup_py():
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip('koopman_nav is not installed in this interpreter (run scripts/setup)')
    installed = {ep.name: ep for ep in dist.entry_points if ep.group == 'console_scripts'}
    declared = {e.partition('=')[0].strip(): e.partition('=')[2].strip()
                for e in _declared_console_scripts()}
    assert {name: ep.value for name, ep in installed.items()} == declared
    for ep in installed.values():
        assert callable(ep.load()), ep


# --- import hygiene -----------------------------------------------------------------------

_IMPORT_PROBE = textwrap.dedent("""
    import importlib, json, os, pkgutil, sys

    skip = set(json.loads(sys.argv[1]))
    import koopman_nav

    def walk(path, prefix):
        # pkgutil.iter_modules lists a directory without importing anything, so skipped
        # packages (koopman_nav.nodes) are never imported, not even their __init__.
        for info in pkgutil.iter_modules([path], prefix):
            leaf = info.name.rsplit('.', 1)[-1]
            if info.name in skip or 'launch' in leaf:
                continue
            yield info.name
            if info.ispkg:
                yield from walk(os.path.join(path, leaf), info.name + '.')

    imported, culprit = ['koopman_nav'], None
    for name in walk(koopman_nav.__path__[0], 'koopman_nav.'):
        importlib.import_module(name)
        imported.append(name)
        if culprit is None and 'rclpy' in sys.modules:
            culprit = name
    print(json.dumps({'imported': imported, 'rclpy': 'rclpy' in sys.modules,
                      'culprit': culprit}))
""")


@pytest.mark.process
def test_core_modules_import_without_rclpy():
    """
    Import every module except the ROS adapters in a fresh interpreter; rclpy must stay out.

    The package is walked with pkgutil, so new modules are covered without editing this test.
    """
    result = subprocess.run(
        [sys.executable, '-c', _IMPORT_PROBE, json.dumps(ROS_ADAPTER_PACKAGES)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert 'koopman_nav' in report['imported']
    assert not any(name.startswith(ROS_ADAPTER_PACKAGES) for name in report['imported'])
    assert report['rclpy'] is False, f"importing {report['culprit']} imported rclpy"


# --- source rules -------------------------------------------------------------------------

def _package_lines():
    """Yield (relative path, line number, line) for every line of every koopman_nav source."""
    for path in sorted((REPO_ROOT / PACKAGE).rglob('*.py')):
        rel = path.relative_to(REPO_ROOT)
        for number, line in enumerate(path.read_text(encoding='utf-8').splitlines(), start=1):
            yield rel, number, line


def test_every_module_has_a_docstring():
    missing = [str(path.relative_to(REPO_ROOT))
               for path in sorted((REPO_ROOT / PACKAGE).rglob('*.py'))
               if ast.get_docstring(ast.parse(path.read_text(encoding='utf-8'))) is None]
    assert not missing, 'modules without a docstring: ' + ', '.join(missing)


def test_no_open_work_markers():
    markers = ('TO' + 'DO', 'FIX' + 'ME', 'X' + 'XX')
    found = [f'{rel}:{number}: {line.strip()}' for rel, number, line in _package_lines()
             if any(marker in line for marker in markers)]
    assert not found, '\n'.join(found)


# --- scripts ------------------------------------------------------------------------------

@pytest.mark.parametrize('script', ['scripts/setup', 'scripts/test', 'scripts/demo',
                                    'scripts/lock', '.ci/run'])
@pytest.mark.process
def test_scripts_are_executable(script):
    path = REPO_ROOT / script
    assert os.access(path, os.X_OK), f'{script} is not executable'
    assert path.read_text().startswith('#!/usr/bin/env bash\n')
    tracked = subprocess.run(['git', 'ls-files', '--stage', '--', script], cwd=REPO_ROOT,
                             capture_output=True, text=True)
    if tracked.returncode == 0 and tracked.stdout.strip():
        assert tracked.stdout.split()[0] == '100755', f'git records {script} as non-executable'


@pytest.mark.process
def test_env_sh_keeps_dds_on_loopback():
    env = {k: v for k, v in os.environ.items()
           if k not in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'  # must be overridden, not kept
    script = ('source scripts/env.sh && echo "$ROS_AUTOMATIC_DISCOVERY_RANGE $ROS_DOMAIN_ID '
              '$PYTHONUNBUFFERED $VIRTUAL_ENV"')
    result = subprocess.run(['bash', '-c', script], cwd=REPO_ROOT, env=env,
                            capture_output=True, text=True, check=True)
    discovery, domain, unbuffered, venv = result.stdout.split()
    assert discovery == 'LOCALHOST'
    assert 0 <= int(domain) <= 101
    assert unbuffered == '1'
    assert Path(venv) == REPO_ROOT / '.venv'
    env['ROS_DOMAIN_ID'] = '7'
    result = subprocess.run(['bash', '-c', script], cwd=REPO_ROOT, env=env,
                            capture_output=True, text=True, check=True)
    assert result.stdout.split()[1] == '7'


@pytest.mark.process
def test_scripts_test_fails_when_no_test_runs(tmp_path):
    """scripts/test must not turn pytest's exit 5 (nothing collected) into success."""
    result = subprocess.run(
        [str(REPO_ROOT / 'scripts' / 'test'), '-q', '-p', 'no:cacheprovider',
         '-k', 'this_selects_no_test_at_all', str(REPO_ROOT / 'test' / 'test_package.py')],
        cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 5, result.stdout + result.stderr


# --- colcon -------------------------------------------------------------------------------

def _colcon():
    colcon = Path(sys.executable).with_name('colcon')
    if colcon.exists():
        return [str(colcon)]
    found = shutil.which('colcon')
    if found is None:
        pytest.fail('colcon is not installed (it is part of requirements.txt)')
    return [found]


@pytest.mark.process
@pytest.mark.colcon
def test_colcon_build_installs_an_ament_python_package(tmp_path):
    src = tmp_path / 'src' / PACKAGE
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in PACKAGE_INPUTS:
        path = REPO_ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        elif path.exists():
            shutil.copy2(path, src / name)
    # Probe files prove the config/ glob end to end, on top of whatever config/ holds.
    probes = {
        'config/zz_colcon_probe.yaml': 'share/koopman_nav/config/zz_colcon_probe.yaml',
        'config/scenarios/zz_probe.yaml': 'share/koopman_nav/config/scenarios/zz_probe.yaml',
        'launch/zz_probe.launch.py': 'share/koopman_nav/launch/zz_probe.launch.py',
    }
    for rel in probes:
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text('probe: true\n')
    assert not (src / '.venv').exists()

    build, install, log = tmp_path / 'build', tmp_path / 'install', tmp_path / 'log'
    env = dict(os.environ, COLCON_HOME=str(tmp_path / 'colcon_home'))
    env.pop('AMENT_PREFIX_PATH', None)
    env.pop('COLCON_PREFIX_PATH', None)
    result = subprocess.run(
        _colcon() + ['--log-base', str(log), 'build', '--base-paths', 'src',
                     '--build-base', str(build), '--install-base', str(install),
                     '--event-handlers', 'console_cohesion+'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-5000:] + result.stderr[-5000:]

    prefix = install / PACKAGE
    share = prefix / 'share' / PACKAGE
    assert (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    assert (share / 'package.xml').is_file()
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}'
    assert (site / 'site-packages' / PACKAGE / '__init__.py').is_file()
    for installed in probes.values():
        assert (prefix / installed).is_file(), installed
    config = REPO_ROOT / 'config'
    for path in (config.rglob('*') if config.is_dir() else []):
        if path.is_file() and not path.name.startswith('.') and '__pycache__' not in path.parts:
            rel = path.relative_to(REPO_ROOT)
            target = (share / 'launch' / path.name if path.name.endswith('.launch.py')
                      else share / rel)
            assert target.is_file(), f'{rel} was not installed'
    # what `ros2 run koopman_nav <node>` executes: lib/koopman_nav/<node>
    setup_text = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    for name in re.findall(r"'(\w+) = koopman_nav\.nodes\.", setup_text):
        executable = prefix / 'lib' / PACKAGE / name
        assert executable.is_file() and os.access(executable, os.X_OK), executable

    lookup = subprocess.run(
        [sys.executable, '-c',
         'from ament_index_python.packages import get_package_share_directory as g; '
         'print(g("koopman_nav"))'],
        env=dict(env, AMENT_PREFIX_PATH=str(prefix)), cwd=tmp_path,
        capture_output=True, text=True, timeout=120)
    assert lookup.returncode == 0, lookup.stderr
    assert Path(lookup.stdout.strip()).resolve() == share.resolve()
    _installed_nodes_join_the_graph(prefix, site / 'site-packages', env)


NODE_JOIN_DEADLINE_S = 60.0  # [s] bound on the wait for the installed nodes to be discovered


def _installed_nodes_join_the_graph(prefix, site_packages, env):
    """
    Start every installed node as `ros2 run koopman_nav <node>` does and see it join the graph.

    Each lib/koopman_nav/<node> is started with the workspace sourced.
    """
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    setup_text = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    names = re.findall(r"'(\w+) = koopman_nav\.nodes\.", setup_text)
    run_env = dict(env, AMENT_PREFIX_PATH=str(prefix),
                   PYTHONPATH=os.pathsep.join([str(site_packages), env.get('PYTHONPATH', '')]))
    context = Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('colcon_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    processes = [subprocess.Popen([str(prefix / 'lib' / PACKAGE / name)], env=run_env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for name in names]
    try:
        deadline = time.monotonic() + NODE_JOIN_DEADLINE_S
        while not set(names) <= set(probe.get_node_names()):
            dead = [(n, p.returncode) for n, p in zip(names, processes) if p.poll() is not None]
            assert not dead, f'installed nodes exited: {dead}'
            assert time.monotonic() < deadline, (
                f'nodes not discovered: {set(names) - set(probe.get_node_names())}')
            executor.spin_once(timeout_sec=0.2)
    finally:
        for process in processes:
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
        executor.shutdown()
        probe.destroy_node()
        context.try_shutdown()


def test_launch_file_compiles_and_starts_every_node(repo_root):
    """Compile the launch file and check it names every node entry (launch is not on PyPI)."""
    import ast
    import re

    path = repo_root / 'launch' / 'simulation.launch.py'
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    compile(tree, str(path), 'exec')
    names = next(node.value for node in ast.walk(tree) if isinstance(node, ast.Assign)
                 and any(getattr(t, 'id', '') == 'NODES' for t in node.targets))
    launched = {element.value for element in names.elts}
    setup_text = (repo_root / 'setup.py').read_text(encoding='utf-8')
    entries = set(re.findall(r"'(\w+) = koopman_nav\.nodes\.", setup_text))
    assert launched <= entries and {'simulator', 'perception_module', 'obstacle_tracker',
                                    'koopman_mpc'} <= launched
    px4 = next(node.value.value for node in ast.walk(tree) if isinstance(node, ast.Assign)
               and any(getattr(t, 'id', '') == 'PX4_NODE' for t in node.targets))
    assert px4 == 'px4_bridge' and px4 in entries


def test_rviz_config_shows_the_package_topics_in_map(repo_root):
    import yaml

    config = yaml.safe_load((repo_root / 'config' / 'koopman_nav.rviz').read_text())
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == 'map'
    topics = {d['Topic']['Value'] for d in manager['Displays'] if 'Topic' in d}
    assert topics == {'lidar/points', 'obstacles/markers', 'koopman_mpc/markers',
                      'koopman_mpc/plan', 'uav/odom'}
    sources = '\n'.join(p.read_text() for p in (repo_root / 'koopman_nav' / 'nodes').glob('*.py'))
    assert all(f"'{topic}'" in sources for topic in topics)  # every one is published
    launch = (repo_root / 'launch' / 'simulation.launch.py').read_text()
    assert "'koopman_nav.rviz'" in launch and "package='rviz2'" in launch
