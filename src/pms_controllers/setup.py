from glob import glob

from setuptools import find_packages, setup

package_name = 'pms_controllers'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PMS servo toolkit maintainers',
    maintainer_email='pms-toolkit@example.org',
    description='Velocity and position controller nodes for the PMS servo, and controller design.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'velocity_controller = pms_controllers.velocity_node:main',
            'position_controller = pms_controllers.position_node:main',
            'design = pms_controllers.design_cli:main',
        ],
    },
)
