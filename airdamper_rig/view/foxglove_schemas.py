"""The Foxglove SDK's schema objects of a ROS message or service type (ros2msg text, CDR encoding)."""

from __future__ import annotations

from foxglove import MessageSchema, Schema, ServiceSchema

from airdamper_rig.view.schemas import message_schema, service_schemas


def topic_schema(msgtype: str) -> Schema:
    """The channel schema of ``msgtype`` (``pkg/msg/Name``); SchemaError when its definition is missing."""
    return Schema(name=msgtype, encoding="ros2msg", data=message_schema(msgtype).encode())


def service_schema(srvtype: str) -> ServiceSchema:
    """The request and response schemas of ``srvtype`` (``pkg/srv/Name``); SchemaError when missing."""
    request, response = service_schemas(srvtype)
    return ServiceSchema(
        srvtype,
        request=MessageSchema(
            encoding="cdr",
            schema=Schema(name=f"{srvtype}_Request", encoding="ros2msg", data=request.encode()),
        ),
        response=MessageSchema(
            encoding="cdr",
            schema=Schema(name=f"{srvtype}_Response", encoding="ros2msg", data=response.encode()),
        ),
    )
