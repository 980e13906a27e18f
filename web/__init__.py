"""Browser teleoperation UI (viser); talks to the backend only through the Zenoh bus."""
