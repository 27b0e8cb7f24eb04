"""The compiled backend: the PP/PF laws as a MuJoCo engine plugin (C), its loader and MJCF.

* ``src/law_core.{h,c}``: the laws of THEORY section 3 on one measured state, in C (the same
  equations as controllers/laws.py; a second plugin can share the header).
* ``src/law_plugin.c``: the ``mjpPlugin`` "dualarm.law" (an actuator plugin) built from it.
* `loader`: finds the built library, loads it once per process, says why not.
* `mjcf`: turns a scene's MJCF into one whose arm actuators are driven by the plugin.
* `backend`: chooses the backend of a run and binds the plugin's state (the setpoint).

The library is built at install time (setup.py); without a compiler the install still
succeeds and ``controller.backend = "auto"`` runs the Python reference.
"""

from dualarm_sim.native.loader import PLUGIN_NAME, library_path, load_plugin, plugin_status

__all__ = ["PLUGIN_NAME", "library_path", "load_plugin", "plugin_status"]
