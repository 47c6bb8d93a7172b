"""Setuptools entry for the flex_estimator ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'flex_estimator'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
# Paths are relative to this file's folder (pip and colcon both run setup.py from there).
config_files = sorted(glob('config/*.yaml'))
if config_files:
    data_files.append(('share/' + package_name + '/config', config_files))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='flexarm maintainers',
    maintainer_email='flexarm@example.com',
    description='State estimator of the flexible arm from its sensors.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'state_estimator = flex_estimator.node:main',
        ],
    },
)
