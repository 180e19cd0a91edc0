import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'ehra_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml') + glob('config/*.xml')),
        (os.path.join('share', package_name, 'config', 'scenarios'), glob('config/scenarios/*.yaml')),
        (os.path.join('share', package_name, 'scripts'), glob('scripts/*.sh')),
    ],
    # ROS 2 itself (rclpy, message packages) is deliberately absent: it comes from
    # the apt install on a ROS machine, or from requirements-ros-pip.txt in our venv.
    install_requires=['setuptools', 'numpy', 'cvxpy', 'mcap', 'rosbags>=0.11.9', 'pyyaml'],
    # dask: `ehra sweep --dask-scheduler` (ehra_ros.sim.sweep.cluster), on the client and on every worker.
    extras_require={'test': ['pytest', 'pytest-xdist', 'pytest-timeout>=2.1', 'mcap-ros2-support'], 'figures': ['matplotlib'],
                    'dask': ['dask[distributed]>=2024.1']},
    zip_safe=True,
    maintainer='ehra_ros developers',
    maintainer_email='ehra_ros@example.com',
    description='EHRA test-rig emulator with NUIO-based fault-tolerant control as a ROS 2 node graph',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'ehra = ehra_ros.cli:main',
            'plant = ehra_ros.nodes.plant_node:main',
            'fault_injector = ehra_ros.nodes.fault_injector_node:main',
            'fdi = ehra_ros.nodes.fdi_node:main',
            'controller = ehra_ros.nodes.controller_node:main',
            'recorder = ehra_ros.nodes.recorder_node:main',
            'player = ehra_ros.nodes.player_node:main',
        ],
    },
)
