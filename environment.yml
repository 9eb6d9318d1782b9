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
      - numpy>=1.26
      - scipy>=1.11
      - sympy>=1.12
      - numba>=0.59
      - matplotlib>=3.8
      - tqdm>=4.66
      - ipywidgets>=8.1
      - ipykernel>=6.29
      - nbclient>=0.10
      - nbformat>=5.9
      - pymoo>=0.6.1
      - control>=0.10
      - opencv-python-headless>=4.9
      - dask>=2024.1
      - distributed>=2024.1
      # [project.optional-dependencies] dev
      - pytest>=8
      - nbval>=0.11
      - hypothesis>=6.100
      - ruff>=0.5
      - nbstripout>=0.7
      - playwright>=1.44
      # [project.optional-dependencies] hardware
      - pyserial>=3.5
      # [project.optional-dependencies] lab
      - jupyterlab>=4.1
      # the package itself
      - -e .
