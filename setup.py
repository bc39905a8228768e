"""Offline hyperparameter selection (OHS) for offline RL, built on Acme."""

import setuptools

# Every version is fixed in constraints.txt; these name what the project uses.
INSTALL_REQUIRES = [
    'dm-acme[tf]',
    'tensorflow',
    'keras',
    'tensorflow-estimator',
    'tensorflow-probability',
    'tensorflow-datasets',
    'dm-reverb',
    'dm-launchpad',
    'dm-sonnet',
    'trfl',
    'dm-env',
    'dm-tree',
    'protobuf',
    'numpy',
    'jax[cpu]',
    'jaxlib',
    'gym',
    'dm-control',
    'mujoco',
    'absl-py',
    'matplotlib',
    'scipy',
    'tqdm',
    'jinja2',
    'psutil',
]

TEST_REQUIRES = [
    'pytest',
    'pytest-timeout',
]

setuptools.setup(
    name='ohs',
    version='0.1.0',
    description=('Offline hyperparameter selection for offline RL: Launchpad '
                 'programs of BC, CRR, D4PG learners, FQE and ground truth.'),
    packages=setuptools.find_packages(
        include=['common', 'common.*', 'offline', 'offline.*', 'agents',
                 'agents.*', 'evaluation', 'evaluation.*', 'launch',
                 'launch.*']),
    python_requires='>=3.10,<3.11',
    install_requires=INSTALL_REQUIRES,
    extras_require={'test': TEST_REQUIRES},
    entry_points={
        'console_scripts': [
            'ohs-make-dataset=offline.generation.cli:run',
            'ohs-dataset-info=offline.dataset_info:run',
            'ohs-fqe=agents.fqe.cli:run',
            'ohs-model-ope=agents.dynamics.cli:run',
            'ohs-sweep=launch.sweep:run',
            'ohs-report=launch.report_cli:run',
            'ohs-select=launch.select_cli:run',
        ],
    },
)
