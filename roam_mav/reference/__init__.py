"""What the MPC is asked to track, between a source (the mission, streamed position targets)
and the controller: the reference governor (:mod:`.governor`) and the geofence (:mod:`.fence`)."""
