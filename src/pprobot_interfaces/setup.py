from setuptools import find_packages, setup

package_name = 'pprobot_interfaces'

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
    description='The pprobot graph contract: topic names, message types, QoS profiles, joint names, frame ids and message-to-numpy conversions (common_interfaces only).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
