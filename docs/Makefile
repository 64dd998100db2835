# Documentation of fsmc_sym:  make -C docs html  -> docs/_build/html/index.html
# Needs sphinx (pip install -e '.[test]' installs it). Warnings are errors (-W).
SPHINXBUILD ?= python -m sphinx
SPHINXOPTS ?= -W --keep-going -q
BUILDDIR ?= _build

html:
	$(SPHINXBUILD) -b html $(SPHINXOPTS) . $(BUILDDIR)/html

clean:
	rm -rf $(BUILDDIR)

.PHONY: html clean
