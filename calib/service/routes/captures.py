"""``/captures``: upload a capture file (``calibrate``), list and read the stored ones (``read``).

The upload's mapping options are query parameters parsed by :meth:`calib.io.reading.ReadingOptions.from_query`,
the command line's own parser; :func:`capture_parameters` documents them in OpenAPI from the same table.
"""

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, Response
from starlette.concurrency import run_in_threadpool

from calib.core.errors import TooLarge
from calib.io.reading import OPTIONS, ReadingOptions

from ..deps import StoreDep, UploadLimit, require_role
from ..pages import Page, linked, page_of
from ..registry import check_instrument
from ..schemas import AUTH_ERRORS, CaptureId, CaptureRecord, InstrumentQuery, errors

OCTET_STREAM = "application/octet-stream"

router = APIRouter(tags=["captures"], dependencies=[require_role("read")], responses=AUTH_ERRORS)


def capture_parameters() -> list[dict[str, Any]]:
    """The upload's query parameters but ``instrument`` in OpenAPI's words, from the table they are parsed by
    (:data:`calib.io.reading.OPTIONS`): each named as the command line's flag without its dashes."""
    kinds = {float: "number", int: "integer", str: "string"}
    out = []
    for option in OPTIONS:
        schema: dict[str, Any] = {"type": kinds[option.kind]}
        if option.choices:
            schema["enum"] = list(option.choices)
        out.append({"name": option.flag, "in": "query", "required": False, "schema": schema,
                    "description": option.help})
    return out


@router.post(
    "/captures", status_code=201, response_model=CaptureRecord, dependencies=[require_role("calibrate")],
    responses={201: {"description": "a new capture, stored"},
               200: {"model": CaptureRecord, "description": "the same bytes were stored already (the same capture)"},
               **errors({409: "the same bytes are stored for another instrument or reading",
                         413: "over the server's --max-upload-mb",
                         415: "a body that is not application/octet-stream"}),
               **errors({422: "a capture that does not read, with the reader's message; a bad instrument id or "
                              "query parameter"})},
    openapi_extra={"requestBody": {"required": True, "content": {
        OCTET_STREAM: {"schema": {"type": "string", "format": "binary"}}}},
        "parameters": capture_parameters()},
    description="Store a capture file, sent as the body. Query parameters besides `instrument`: the "
                "command line's mapping options, named as its flags without the dashes "
                "(`format` is found from npz, HDF5 and MATLAB bytes; CSV and raw need it said).")
async def upload_capture(request: Request, response: Response, instrument: InstrumentQuery,
                         store: StoreDep, max_bytes: UploadLimit) -> dict:
    check_instrument(instrument)
    options = ReadingOptions.from_query(request.query_params.multi_items())
    kind = request.headers.get("content-type", OCTET_STREAM).partition(";")[0].strip().lower()
    if kind != OCTET_STREAM:
        raise HTTPException(415, f"send the capture file's bytes as the body, Content-Type {OCTET_STREAM} "
                                 f"(not {kind or 'empty'})")
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > max_bytes:
        raise TooLarge(f"the upload ({int(declared):,} bytes) is over the limit of {max_bytes:,} bytes "
                       "(the server's --max-upload-mb)")
    with store.receive(max_bytes=max_bytes) as upload:
        async for chunk in request.stream():
            upload.write(chunk)
        record, new = await run_in_threadpool(store.add, upload, instrument=instrument, options=options)
    response.status_code = 201 if new else 200
    response.headers["Location"] = f"{request.app.root_path}/api/v1/captures/{record['id']}"
    return record


@router.get("/captures", response_model=list[CaptureRecord],
            responses=errors({422: "a malformed instrument id or cursor"}))
def list_captures(store: StoreDep, request: Request, response: Response, page: Annotated[Page, Depends(page_of)],
                  instrument: InstrumentQuery | None = None) -> list[dict]:
    """The stored captures (of `instrument`, if given), newest first; `limit` at a time (more: the `Link`
    header's next page)."""
    records, cursor = store.listed(instrument, page)
    linked(request, response, page, cursor)
    return records


@router.get("/captures/{capture_id}", response_model=CaptureRecord,
            responses=errors({404: "no such capture", 422: "a capture id that is no sha256 (64 hex digits)"}))
def get_capture(capture_id: CaptureId, store: StoreDep) -> dict:
    return store.get(capture_id)


__all__ = ["OCTET_STREAM", "capture_parameters", "router"]
