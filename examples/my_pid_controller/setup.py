from setuptools import setup

package_name = 'my_pid_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ehra_ros developers',
    maintainer_email='ehra_ros@example.com',
    description='A PID controller and a residual FDI for the ehra_ros rig, joined by its contract',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = my_pid_controller.controller:main',
            'residual_fdi = my_pid_controller.residual_fdi:main',
        ],
        # Plugins for the rig's own nodes and fast paths (docs/your_algorithm.md): --controller ff_pid, --fdi residual.
        'ehra_ros.controllers': ['ff_pid = my_pid_controller.plugins:FeedForwardPid'],
        'ehra_ros.fdis': ['residual = my_pid_controller.plugins:ResidualFdi'],
    },
)
