"""Setuptools entry for the flex_bringup ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'flex_bringup'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
    # The run script lands beside the console scripts, so that on a full ROS 2 install
    # `ros2 run flex_bringup run_stack.sh ...` finds it.
    ('lib/' + package_name, ['scripts/run_stack.sh']),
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
    description='Bringing the stack up: deployments, run script, stack config, Python API.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'composed_stack = flex_bringup.stack:main',
            'chained_stack = flex_bringup.chained:main',
            'lifecycle_manager = flex_bringup.lifecycle_manager:main',
        ],
    },
)
