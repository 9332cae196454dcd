"""Generated protobuf and gRPC code of helpcue.v1 (scripts/gen_protos). DO NOT EDIT."""
