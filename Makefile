# Convenience targets; the README's two commands are the reference.
.PHONY: install reproduce test unit notebooks lint strip benchmarks readme-figures

install:
	python -m pip install -e ".[dev,hardware]"
	nbstripout --install --attributes .gitattributes

reproduce:
	fishlab reproduce

test:
	python -m pytest

unit:
	python -m pytest tests

notebooks:
	python -m pytest notebooks

lint:
	ruff check .

strip:
	nbstripout notebooks/*.ipynb

benchmarks:
	for b in benchmarks/*.py; do echo "== $$b"; python $$b; done

# refresh the README's figures from the last `fishlab reproduce`
README_FIGURES = fig01_robot_geometry fig02_dual_loop fig03_setup fig04_trajectories fig05_position_error \
	fig06_angle_error fig07_error_scores fig08_effort nb08_variant_trials nb08_yaw_ratio_vs_inertia \
	nb09_claims_map
readme-figures:
	mkdir -p docs/figures
	for f in $(README_FIGURES); do cp results/figures/$$f.png docs/figures/; done
