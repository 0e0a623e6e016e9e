"""The runtime's own OPC UA server: the operator's ``SetMode`` method (the run file's ``[control]``).

The runtime is a *client* of the plant's server, and a test bed's server is the plant's own (a PLC,
a vendor's gateway), in which the runtime cannot add a method. The operator's method therefore
lives in a small server the runtime serves itself, next to its dashboard: under ``Objects/Runtime``
in the namespace :data:`CONTROL_NAMESPACE`,

* ``SetMode(Mode: String, ManualInputs: Double[])`` asks for ``auto``, ``nominal`` or ``manual``
  from the next tick on (``ManualInputs``, optional: the operator's inputs in manual), exactly as
  the dashboard's ``POST /api/mode`` does (:meth:`Runtime.request_mode
  <adaptive_ies.runtime.loop.Runtime.request_mode>`: logged as a ``mode`` event, bumpless). A bad
  mode name or bad inputs answer ``BadInvalidArgument``, leave the mode as it was and are logged as
  a ``refused_write`` event;
* ``Mode`` and ``Source`` (String, read-only) show the mode and the command's source after each tick.

It is secured as the plant's server is: only ``Basic256Sha256`` with ``SignAndEncrypt``, only the
user-name token, only the client certificates in ``peer_certificates`` (the operators' stations),
and the user manager refuses a session without a trusted channel certificate; no security only with
``--insecure``, on a loopback address.
"""

from __future__ import annotations

from typing import Any

from ..exceptions import ValidationError

__all__ = ["ControlServer", "CONTROL_NAMESPACE", "CONTROL_URI"]

#: Namespace URI of the runtime's own nodes.
CONTROL_NAMESPACE = "urn:adaptive-ies:runtime-control"
#: Application URI of the runtime's server (in its certificate: the runtime's own pair serves).
CONTROL_URI = "urn:adaptive-ies:runtime"


class ControlServer:
    """The OPC UA server of a :class:`~adaptive_ies.runtime.loop.Runtime` (its ``SetMode`` method).

    Parameters
    ----------
    runtime : Runtime
        The runtime it commands; its config's ``control_endpoint`` and ``control_security``.
    """

    def __init__(self, runtime: Any):
        self.runtime = runtime
        self._server: Any = None
        self._mode: Any = None
        self._source: Any = None
        self._who = "opcua"

    async def start(self) -> None:
        """Create the object and its method, start listening."""
        from asyncua import ua

        from .plant import secured_server

        cfg = self.runtime.config
        sec = cfg.control_security
        server = await secured_server(sec, cfg.control_endpoint, "adaptive-ies runtime", CONTROL_URI)
        if sec.secure:
            self._who = f"opcua:{sec.user}"
        idx = await server.register_namespace(CONTROL_NAMESPACE)
        obj = await server.nodes.objects.add_object(idx, "Runtime")
        self._mode = await obj.add_variable(idx, "Mode", ua.Variant(self.runtime.mode, ua.VariantType.String))
        self._source = await obj.add_variable(idx, "Source", ua.Variant(self.runtime.source or "",
                                                                        ua.VariantType.String))
        mode_arg = ua.Argument(Name="Mode", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1,
                               Description=ua.LocalizedText("auto, nominal or manual"))
        inputs_arg = ua.Argument(Name="ManualInputs", DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=1,
                                 ArrayDimensions=[0], Description=ua.LocalizedText("the operator's inputs (manual)"))
        result_arg = ua.Argument(Name="Requested", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1)
        await obj.add_method(idx, "SetMode", self._set_mode, [mode_arg, inputs_arg], [result_arg])
        self._server = server
        await server.start()

    async def _set_mode(self, parent: Any, *args: Any) -> Any:
        """``SetMode(Mode, [ManualInputs])``: queue the change (the tick applies and logs it)."""
        from asyncua import ua

        mode = args[0].Value if args else None
        manual = args[1].Value if len(args) > 1 else None
        try:
            if not isinstance(mode, str) or len(args) > 2:
                raise ValidationError("SetMode: expected a mode name (String) and optional manual inputs (Double[])")
            if manual == []:
                manual = None
            self.runtime.request_mode(mode, manual, who=self._who)
        except (ValidationError, TypeError, ValueError) as exc:
            self.runtime.event("refused_write", path="opcua:SetMode", reason=str(exc).splitlines()[0], by=self._who)
            return ua.StatusCode(ua.StatusCodes.BadInvalidArgument)
        return [ua.Variant(mode, ua.VariantType.String)]

    async def publish(self, runtime: Any = None, record: Any = None) -> None:
        """Show the mode and the source after a tick (an ``on_tick`` callback)."""
        from asyncua import ua

        if self._server is None:
            return
        rt = self.runtime
        await self._server.write_attribute_value(self._mode.nodeid, ua.DataValue(ua.Variant(rt.mode,
                                                                                           ua.VariantType.String)))
        await self._server.write_attribute_value(self._source.nodeid, ua.DataValue(
            ua.Variant(rt.source or "", ua.VariantType.String)))

    async def stop(self) -> None:
        """Stop listening."""
        if self._server is not None:
            await self._server.stop()
            self._server = None
