from glob import glob

from setuptools import find_packages, setup

package_name = 'pms_ident'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PMS servo toolkit maintainers',
    maintainer_email='pms-toolkit@example.org',
    description='Experiments, MCAP rosbag2 record and replay, identification for the PMS servo.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'experiment = pms_ident.experiment_node:main',
            'recorder = pms_ident.recorder_node:main',
            'player = pms_ident.player_node:main',
            'identifier = pms_ident.identifier_node:main',
            'bag-info = pms_ident.bag_info:main',
            'bag-repair = pms_ident.bag_repair:main',
            'identify = pms_ident.identify_cli:main',
            'lab = pms_ident.lab.main:main',
            'live = pms_ident.live_node:main',
            'rig = pms_ident.rig:main',
        ],
    },
)
