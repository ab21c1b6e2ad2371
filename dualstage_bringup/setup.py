from setuptools import find_packages, setup

package_name = 'dualstage_bringup'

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
    description='bringup (the dualstage graph as processes, judged) and the composed graph.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bringup = dualstage_bringup.bringup_cli:main',
            'graph = dualstage_bringup.graph_cli:main',
        ],
    },
)
