"""Packaging of the ament_python package `furuta_bringup`."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'furuta_bringup'

setup(
    name=package_name,
    version='0.1.0',
    # package_dir '.' makes editable installs a plain .pth entry for this folder: with the
    # default import-hook mode, `import <pkg>` run from the repo root finds the outer
    # folder as a namespace package instead of the real package.
    package_dir={'': '.'},
    packages=find_packages(include=[package_name, f'{package_name}.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{package_name}']),
        (f'share/{package_name}', ['package.xml']),
        (f'share/{package_name}/config', sorted(glob('config/*.yaml') + glob('config/*.json'))),
        (f'share/{package_name}/urdf', sorted(glob('urdf/*.urdf'))),
    ],
    # Runtime dependencies are declared in package.xml (rosdep) and pinned in the
    # top-level requirements.txt (pip); keep setuptools' own resolver out of it.
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.11',
    maintainer='Furuta stack maintainers',
    maintainer_email='furuta@example.com',
    description='Parameter files, launch-free bringup',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'furuta = furuta_bringup.entry:furuta',
            'recorder = furuta_bringup.entry:recorder',
            'composed = furuta_bringup.entry:composed',
            'viewer = furuta_bringup.entry:viewer',
        ],
    },
)
