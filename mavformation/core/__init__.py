"""Pure math of the paper's controller: no sockets, no pymavlink, no zenoh, no files, no clock."""
