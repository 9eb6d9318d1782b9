# Conda environment for fishlab. Same dependencies as pyproject.toml (tests/test_repository.py
# fails when the two drift apart). Everything is installed by pip inside the environment so the
# package names and bounds are exactly those of pyproject.toml.
#   conda env create -f environment.yml && conda activate fishlab
name: fishlab
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      # [project] dependencies
      - numpy>=1.26,<3
      - scipy>=1.11,<2
      - sympy>=1.12,<2
      - numba>=0.59,<0.69
      - matplotlib>=3.8,<4
      - tqdm>=4.66,<5
      - ipywidgets>=8.1,<9
      - ipykernel>=6.29,<8
      - nbclient>=0.10,<0.12
      - nbformat>=5.9,<6
      - pymoo>=0.6.1,<0.7
      - control>=0.10,<0.11
      - opencv-python-headless>=4.9,<6
      - dask>=2024.1,<2027
      - distributed>=2024.1,<2027
      # [project.optional-dependencies] dev
      - pytest>=8,<10
      - nbval>=0.11,<0.12
      - hypothesis>=6.100,<7
      - ruff>=0.5,<0.18
      - nbstripout>=0.7,<1
      - playwright>=1.44,<2
      # [project.optional-dependencies] hardware
      - pyserial>=3.5,<4
      # [project.optional-dependencies] lab (nbstripout, listed under dev above, is in it too)
      - jupyterlab>=4.1,<5
      # the package itself
      - -e .
