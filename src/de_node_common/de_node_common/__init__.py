"""de_node_common: the node runtime every node package shares (see package.xml)."""
