from setuptools import find_packages, setup

package_name = 'dualstage_sim'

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
    description=(
        'Plant simulator node over a ROS-free supervisor, offline closed-loop simulator, '
        'metrics, plots and report.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim = dualstage_sim.sim_node:main',
            'simulate = dualstage_sim.simulate_cli:main',
            'report = dualstage_sim.report_cli:main',
        ],
    },
)
