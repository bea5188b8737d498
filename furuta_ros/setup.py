"""Packaging of the ament_python package `furuta_ros`."""

from setuptools import find_packages, setup

package_name = 'furuta_ros'

setup(
    name=package_name,
    version='0.1.0',
    # package_dir '.' makes editable installs a plain .pth entry for this folder: with the
    # default import-hook mode, `import <pkg>` run from the repo root finds the outer
    # folder as a namespace package instead of the real package.
    package_dir={'': '.'},
    packages=find_packages(include=[package_name, f'{package_name}.*']),
    # the Fast DDS profile every node process loads (furuta_ros.dds_profile)
    package_data={package_name: ['fastdds_profiles.xml', 'fastdds_profiles_loopback.xml']},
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
    description='The rclpy layer every node shares: parameters, QoS, stamps, CDR, '
                'diagnostics, main()',
    license='Apache-2.0',
)
