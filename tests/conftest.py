"""Session-wide test set-up.

liblsl reads its configuration once per process, at the first outlet, inlet or
resolver, and by default it announces streams by multicast on every network
interface. Tests must only talk to this machine, so before any test module is
imported LSL is pointed at a machine-only configuration (loopback, no IPv6).
"""

import tempfile

from wsnmocap.outputs import use_local_only_config

use_local_only_config(tempfile.mkdtemp(prefix="wsnmocap-lsl-session-"))
