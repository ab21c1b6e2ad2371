from setuptools import find_packages, setup

package_name = 'dualstage_governor'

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
        'Reference governor (Problem 1): bang-bang profiles, FIR coarse reference, '
        'feasibility and slowdown.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'governor = dualstage_governor.governor_node:main',
        ],
    },
)
