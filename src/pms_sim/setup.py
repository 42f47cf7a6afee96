from glob import glob

from setuptools import find_packages, setup

package_name = 'pms_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PMS servo toolkit maintainers',
    maintainer_email='pms-toolkit@example.org',
    description='Model and simulator of the Feedback 33-927 PMS DC servo (ROS-free).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'model = pms_sim.model_cli:main',
        ],
    },
)
