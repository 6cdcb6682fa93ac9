from setuptools import find_packages
from setuptools import setup

package_name = 'de_node_common'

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
        'The node runtime shared by every DEA node package: main() and signal handling, '
        'parameter descriptors, ~/status, QoS by role, topic names, stamps and stamp guards.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
)
