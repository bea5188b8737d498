"""Packaging of the ament_python package `furuta_bench`."""

from setuptools import find_packages, setup

package_name = 'furuta_bench'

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
    ],
    # Runtime dependencies are declared in package.xml (rosdep) and pinned in the
    # top-level requirements.txt (pip); keep setuptools' own resolver out of it.
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.11',
    maintainer='Furuta stack maintainers',
    maintainer_email='furuta@example.com',
    description='Benchmark harness of furuta bench and its bare relay chain',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'relay_chain = furuta_bench.entry:relay_chain',
        ],
    },
)
