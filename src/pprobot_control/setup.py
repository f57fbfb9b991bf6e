from setuptools import find_packages, setup

package_name = 'pprobot_control'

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
    description='Visual PID controller (eq. 44, 2 kHz) and reference node of the pprobot rig.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller_node = pprobot_control.controller_node:main',
            'reference_node = pprobot_control.reference_node:main',
        ],
    },
)
