"""Packaging of the ROS-free core `furuta_core` (colcon package root is this folder)."""

from setuptools import find_packages, setup

package_name = 'furuta_core'

setup(
    name=package_name,
    version='0.1.0',
    # package_dir '.' makes editable installs a plain .pth entry for this folder: with the
    # default import-hook mode, `import <pkg>` run from the repo root finds the outer
    # folder as a namespace package instead of the real package.
    package_dir={'': '.'},
    packages=find_packages(include=[package_name, f'{package_name}.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{package_name}']),
        (f'share/{package_name}', ['package.xml']),
    ],
    # Runtime dependencies are declared in package.xml (rosdep) and pinned in the
    # top-level requirements.txt (pip); keep setuptools' own resolver out of it.
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.11',
    maintainer='Furuta stack maintainers',
    maintainer_email='furuta@example.com',
    description='ROS-free core of the Furuta-pendulum friction-compensation stack',
    license='Apache-2.0',
    # The built-in friction compensators, registered as a plugin registers its own
    # (furuta_core.plugins, docs/compensators.md): `method` is any name of this group.
    entry_points={
        'furuta.compensators': [
            'none = furuta_core.compensators:NoCompensator',
            'coulomb = furuta_core.compensators:CoulombCompensator',
            'stiction = furuta_core.compensators:StictionCompensator',
            'lugre = furuta_core.compensators:LuGreObserver',
            'lugre_feedback = furuta_core.compensators:LuGreFeedbackObserver',
        ],
    },
)
