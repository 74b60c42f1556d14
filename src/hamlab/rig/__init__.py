"""Hardware backends of the elbow rig.

:mod:`hamlab.rig.protocol` (the microcontroller protocol), :mod:`hamlab.rig.serial_link`
(its host client), :mod:`hamlab.rig.emulator` (the firmware core on a simulated rig) and
:mod:`hamlab.rig.native` (the core as a native library) are imported by name; this
package imports nothing so that each backend's dependencies stay optional.
"""
