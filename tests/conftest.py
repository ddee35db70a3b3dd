"""Test-session set-up: the simulations under test run on one core each, as the ``quadnav``
command's do (:func:`sim.runner.use_one_core`; the pytest-xdist workers share the machine)."""

from sim.runner import use_one_core

use_one_core()
