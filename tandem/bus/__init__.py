"""The Zenoh bus: sessions and the router (`session`), who may join and publish what (`security`), the cell's TLS
certificates (`certificates`), and the scenario digest every process checks (`config_digest`)."""
