"""Setuptools build of the koopman_nav ament_python package (colcon, pip and rosdep use it)."""

from pathlib import Path

from setuptools import find_packages, setup

package_name = 'koopman_nav'
_HERE = Path(__file__).resolve().parent


def _share_data_files():
    """
    Install every file under config/ and launch/, keeping their sub-directories.

    config/foo.yaml lands in share/koopman_nav/config, config/scenarios/bar.yaml in
    share/koopman_nav/config/scenarios, launch/simulation.launch.py in share/koopman_nav/launch.
    Globbing means new files need no change here; a missing directory installs nothing.
    """
    groups = {}
    for top in ('config', 'launch'):
        directory = _HERE / top
        files = sorted(directory.rglob('*')) if directory.is_dir() else []
        for path in files:
            if not path.is_file() or path.name.startswith('.') or '__pycache__' in path.parts:
                continue
            rel = path.relative_to(_HERE)
            target = (Path('share', package_name) / rel.parent).as_posix()
            groups.setdefault(target, []).append(rel.as_posix())
    return sorted(groups.items())


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *_share_data_files(),
    ],
    # Like every ROS 2 Python package: the Python dependencies come from rosdep (package.xml)
    # or pip (requirements.txt), not from setuptools.
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='koopman_nav maintainers',
    maintainer_email='maintainers@koopman-nav.invalid',
    description=(
        'Koopman-operator prediction of moving obstacles and convex MPC for PX4 quadrotors '
        'with a 3D LiDAR.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        # ROS 2 node executables (`ros2 run koopman_nav <node>`), one per koopman_nav/nodes node.
        'console_scripts': [
            'simulator = koopman_nav.nodes.simulator_node:main',
            'perception_module = koopman_nav.nodes.perception_node:main',
            'obstacle_tracker = koopman_nav.nodes.tracker_node:main',
            'koopman_mpc = koopman_nav.nodes.koopman_mpc_node:main',
            'px4_bridge = koopman_nav.nodes.px4_bridge_node:main',
        ],
    },
)
