"""ATI Net F/T and Ethernet Axia driver: the RDT codec, an asyncio UDP client and the HTTP calibration
reader. Its contents arrive with the Net F/T issue; the package exists so the layout is fixed now."""
