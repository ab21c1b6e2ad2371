from setuptools import find_packages, setup

package_name = 'dualstage_common'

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
        'ROS-free parameter schema, pattern files and data types shared by the dualstage '
        'packages.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
