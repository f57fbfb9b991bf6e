from setuptools import find_packages, setup

package_name = 'pprobot_vision'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pprobot developers',
    maintainer_email='pprobot@example.com',
    description='Marker tracker of the pprobot rig: ROS-free sub-pixel tracker (compiled by numba) and its node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'tracker_node = pprobot_vision.tracker_node:main',
        ],
    },
)
