"""What the services share and the algorithm never needs: Zenoh transport, the wire
format and its rejects, access control and certificates, stats, MCAP recording, the run
folder (layout, lock, atomic writes, weights versions) and the service shell."""
