from setuptools import find_packages
from setuptools import setup

package_name = 'de_bringup'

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
        'The runner, the named scenarios, the analysis and bag tools, and the recorder, '
        'load_profile and sample_stream nodes of the DEA self-sensing stack.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'recorder = de_bringup.nodes.recorder_node:main',
            'de_run = de_bringup.graph.runner:main',
            'de_scenario = de_bringup.scenarios.run:main',
            'de_bag = de_bringup.tools.de_bag:main',
            'de_calibrate = de_bringup.tools.de_calibrate:main',
            'de_setpoint = de_bringup.tools.de_setpoint:main',
            'load_profile = de_bringup.nodes.load_profile_node:main',
            'sample_stream = de_bringup.nodes.sample_stream_node:main',
            'de_reproduce = de_bringup.scenarios.reproduce:main',
            'de_benchmark = de_bringup.tools.de_benchmark:main',
            'de_identify = de_bringup.tools.de_identify:main',
            'de_tune = de_bringup.tools.de_tune:main',
            'de_tube_diagnostics = de_bringup.tools.de_tube_diagnostics:main',
            'de_docs = de_bringup.tools.de_docs:main',
        ],
    },
)
