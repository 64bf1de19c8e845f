"""The examples: flat scripts with a docstring and a ``main()`` that writes the report; the tests
import them and check their key numbers. Installed as ``skfem_update.gallery.examples`` so that
``skfem-update paper`` runs from a wheel."""
