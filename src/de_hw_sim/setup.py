from setuptools import find_packages
from setuptools import setup

package_name = 'de_hw_sim'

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
        'Simulated self-sensing DEA bench: transducer truth models, power stages, sensors'
        ' with noise, the lockstep clock and the bench node.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'bench = de_hw_sim.bench_node:main',
        ],
    },
)
