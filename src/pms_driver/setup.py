from glob import glob

from setuptools import find_packages, setup

package_name = 'pms_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_heartbeat.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PMS servo toolkit maintainers',
    maintainer_email='pms-toolkit@example.org',
    description='Driver node for the PMS DC servo: simulated, serial and Comedi backends.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver = pms_driver.driver_node:main',
            'serial_emulator = pms_driver.serial_emulator:main',
        ],
    },
)
