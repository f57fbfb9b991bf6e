from setuptools import find_packages, setup

package_name = 'pprobot_sim'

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
    description='Real-time plant simulator node of the pprobot rig: dynamics, encoders and synthetic camera.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant_node = pprobot_sim.plant_node:main',
        ],
    },
)
