from setuptools import find_packages
from setuptools import setup

package_name = 'de_controllers'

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
    maintainer='Dielectric Elastomer Self-Sensing Maintainers',
    maintainer_email='maintainers@de-self-sensing.invalid',
    description=(
        'DEA controllers (PI displacement control, sliding-mode energy control) and '
        'setpoint sources.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'constant_command = de_controllers.constant_command_node:main',
            'pi_controller = de_controllers.pi_controller_node:main',
            'smc_controller = de_controllers.smc_controller_node:main',
            'setpoint_waveform = de_controllers.setpoint_waveform_node:main',
        ],
    },
)
