from setuptools import find_packages, setup

package_name = 'pprobot_model'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['rig.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pprobot developers',
    maintainer_email='pprobot@example.com',
    description='ROS-free core of pprobot: kinematics, dynamics, camera, visual PID law, stability check, offline experiment and metrics of a redundant planar 3-RRR parallel robot.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
