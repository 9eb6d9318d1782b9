# Convenience targets; the README's two commands are the reference.
.PHONY: install reproduce test unit notebooks lint strip benchmarks readme readme-figures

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

# the README's results blocks, docs/figures/ and docs/results/manifest.json from the last full
# `fishlab reproduce` (which publishes them itself; this repeats it for a finished run)
readme:
	fishlab readme

readme-figures: readme
