"""filtered-nerf: depth of field and motion blur from a NeRF in one evaluation per pixel."""

import setuptools

# Lower bounds are the versions the test suite was run with (Python 3.11, CPU).
setuptools.setup(
    name='filtered-nerf',
    version='0.1.0',
    description=__doc__,
    python_requires='>=3.11',
    packages=['internal'],
    py_modules=['train', 'render', 'eval'],
    install_requires=[
        'jax>=0.10.2',
        'flax>=0.12.8',
        'optax>=0.2.9',
        'orbax-checkpoint>=0.12.13',
        'gin-config>=0.5.0',
        'numpy>=2.4',
        'opencv-contrib-python-headless>=5.1',
        'pycolmap>=4.2.1',
        'tqdm>=4.70',
        'matplotlib>=3.11',
    ],
    extras_require={
        'test': ['pytest>=9.0', 'pytest-xdist>=3.9', 'hypothesis>=6.155', 'scikit-image>=0.26',
                 'mitsuba>=3.9.1'],
        'synthetic': ['mitsuba>=3.9.1', 'scikit-image>=0.26'],
    },
)
