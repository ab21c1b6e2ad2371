from setuptools import find_packages, setup

package_name = 'dualstage_bag'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dualstage developers',
    maintainer_email='dualstage@example.com',
    description='rosbag2-format MCAP writer and reader, recorder, replay and reindex (no control package).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = dualstage_bag.recorder_node:main',
            'replay = dualstage_bag.replay_node:main',
            'reindex = dualstage_bag.reindex_cli:main',
        ],
    },
)
