from setuptools import find_packages
from setuptools import setup

package_name = 'de_self_sensing'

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
        'Self-sensing estimators for DEAs: FFT impedance estimation with a polynomial '
        'sensing model, the EKF state and load estimator, and the DE material model they '
        'share.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'fft_estimator = de_self_sensing.fft_estimator_node:main',
            'ekf_estimator = de_self_sensing.ekf_estimator_node:main',
        ],
    },
)
