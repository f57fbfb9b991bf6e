from setuptools import find_packages, setup

package_name = 'pprobot_tools'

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
    description='The pprobot command (offline experiment, gain check, bag record/play/report, '
                'Foxglove view) and robot_markers_node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'pprobot = pprobot_tools.cli:console',
            'robot_markers_node = pprobot_tools.robot_markers_node:main',
        ],
    },
)
